"""The landing logic: Algorithm 2 of the paper as a small state machine around three PIDs.

Pure: plain numbers and enums in, a :class:`SetpointCommand` out; no bus, no settings, no clock.

Laws (paper section IV):

- errors (eq. 13): ``e_x = I_w/2 - x_c``, ``e_y = I_h/2 - y_c``, ``e_theta = 0 - theta`` [px, px,
  rad], from the tracker's state X (eq. 5: x_c = X[0], y_c = X[1], O_w = X[2], O_h = X[3],
  theta = X[4]).
- x/y/yaw PIDs (eq. 14). The image offset of the pad is turned into a body velocity through the
  camera mounting: image +x points along body ``a_x`` and image +y along ``a_y`` (unit vectors in
  the body forward/right plane), ``v_body = -(a_x * PID_x(e_x) + a_y * PID_y(e_y))``. With the
  default mounting (image x = right, image y = back) that is ``vx = +PID(e_y)``,
  ``vy = -PID(e_x)``. ``yaw_rate = -s * PID_theta(e_theta)`` with s = +1 for a proper (not
  mirrored) mounting, so the vehicle turns towards the pad's orientation.
- Height scaling (optional): a pixel error at height h is a metric offset ``e * h / fx``; the xy
  PIDs are fed ``e * h / h_ref`` so the loop gain in metres does not grow as the vehicle descends
  (unscaled, it is h_ref/h times larger at h: 6.7x at 0.6 m from 4 m, which with the vehicle's
  velocity lag oscillates).
- altitude (eq. 15, ON/OFF) on the *measured* height Z_p (telemetry ``height_agl_m``):
  ``u_z = Z_p - Z_f`` if ``|O_w - O_h| < square_tol_px`` and the centring error is below
  ``descend_max_error_px``, else ``u_z = Z_p``. The extra centring condition is ours: descending
  while the pad is far off-centre shrinks the footprint around the wrong spot and can push the
  pad out of view; gating on pixels tightens the metric tolerance as the vehicle gets lower.
  The height target becomes a down velocity ``vz = clamp(k_z * (Z_p - u_z), 0, max_descent)``.
- landing condition (Algorithm 2): ``u_z <= land_height_m`` and ``|e_x|, |e_y| <
  land_max_error_px`` → LAND, latched until deactivation (the autopilot's land takes over).
  Ours in addition: ``|e_theta| < land_max_heading_error_rad`` (AUTO.LAND descends without
  turning, so the heading at hand-over is the landed heading).

Required inputs: a fresh track state (stamp within ``state_timeout_s`` of ``now``, status not
``lost``) and fresh telemetry with the measured height and the gateway phase. Without them the
controller goes to HOLD (zero velocity, no descent) with a reason; ``coasting`` keeps centring on
the prediction but never descends or lands. It is active only while the gateway's phase is
``offboard``; otherwise it holds with all PIDs reset (no wind-up during takeoff).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from schemas import SetpointMode, TrackStatus
from services.controller.pid import GainPreset, Pid

NS_PER_S = 1e9
AXES: dict[str, tuple[float, float]] = {  # body (forward, right) unit vector of each name
    "forward": (1.0, 0.0), "back": (-1.0, 0.0), "right": (0.0, 1.0), "left": (0.0, -1.0)}


def mounting(image_x_axis: str, image_y_axis: str) -> tuple[tuple[float, float],
                                                              tuple[float, float], float]:
    """Body directions of the image axes and the handedness of the mounting.

    Returns:
        (a_x, a_y, s): body (forward, right) unit vectors of image +x and +y, and s = +1 if the
        image is a proper rotation of the body plane (x cross y = down, as for any real camera
        looking down), -1 if mirrored.

    Raises:
        ValueError: unknown axis names or axes that are not perpendicular.
    """
    if image_x_axis not in AXES or image_y_axis not in AXES:
        raise ValueError(f"image axes must be among {sorted(AXES)}, got {image_x_axis!r}, "
                         f"{image_y_axis!r}")
    a_x, a_y = AXES[image_x_axis], AXES[image_y_axis]
    cross = a_x[0] * a_y[1] - a_x[1] * a_y[0]  # (forward x right) component: +1 means down
    if cross == 0.0:
        raise ValueError(f"image axes {image_x_axis!r} and {image_y_axis!r} are not perpendicular")
    return a_x, a_y, cross


@dataclass(frozen=True)
class LandingConfig:
    """Everything the landing logic needs, in plain numbers (built from the settings)."""

    preset: GainPreset
    max_xy_speed_mps: float = 1.0
    max_yaw_rate_radps: float = 0.5
    max_descent_mps: float = 0.5
    descent_step_m: float = 0.3  # Z_f of eq. 15 [m]
    descent_gain_per_s: float = 1.0  # k_z [1/s]: vz = k_z * (Z_p - u_z)
    square_tol_px: float = 5.0
    descend_max_error_px: float = 60.0
    land_height_m: float = 0.6
    land_max_error_px: float = 20.0
    land_max_heading_error_rad: float = 0.05
    state_timeout_s: float = 0.5
    telemetry_timeout_s: float = 0.5
    height_scaled_gains: bool = True
    reference_height_m: float = 4.0
    min_scale_height_m: float = 0.3  # [m] heights below this scale like this one
    image_x_axis: str = "right"
    image_y_axis: str = "back"


@dataclass(frozen=True)
class TrackInput:
    """The tracker's estimate as the controller needs it (X of eq. 5, first five entries)."""

    stamp_ns: int
    status: TrackStatus
    x_c_px: float
    y_c_px: float
    width_px: float  # O_w
    height_px: float  # O_h
    theta_rad: float
    image_width_px: int
    image_height_px: int


@dataclass(frozen=True)
class VehicleInput:
    """The newest telemetry: stamp, measured height above ground, and whether in offboard."""

    stamp_ns: int
    height_agl_m: float
    offboard: bool


@dataclass(frozen=True)
class LandingInputs:
    """One controller step's inputs; ``now_ns`` is the service clock (sim or wall)."""

    now_ns: int
    track: TrackInput | None
    vehicle: VehicleInput | None


@dataclass(frozen=True)
class SetpointCommand:
    """The controller's output, turned into a :class:`schemas.Setpoint` by the shell.

    Velocities in MAV_FRAME_BODY_NED: forward, right, down [m/s]; yaw rate [rad/s].
    ``height_target_m`` is u_z of eq. 15 when computed. ``e_*`` are eq. 13's errors (None when
    there was no usable state).
    """

    mode: SetpointMode
    reason: str
    vx_body_mps: float = 0.0
    vy_body_mps: float = 0.0
    vz_body_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    height_target_m: float | None = None
    e_x_px: float | None = None
    e_y_px: float | None = None
    e_theta_rad: float | None = None


class LandingState(Enum):
    """Where the landing logic stands."""

    INACTIVE = "inactive"  # vehicle not in offboard: hold, PIDs reset
    HOLD = "hold"  # active but inputs not usable: zero velocity, no descent
    TRACK = "track"  # centring and aligning, height held
    DESCEND = "descend"  # centred and square: descending (eq. 15 ON)
    LAND = "land"  # landing condition met: latched


class LandingController:
    """Algorithm 2 with safety states; see the module docstring for the laws.

    Args:
        config: gains, limits, tolerances, timeouts and camera mounting.

    Raises:
        ValueError: a bad mounting (see :func:`mounting`) or non-positive limits.
    """

    def __init__(self, config: LandingConfig) -> None:
        self.config = config
        self._a_x, self._a_y, self._handedness = mounting(config.image_x_axis,
                                                         config.image_y_axis)
        xy, yaw = config.preset.xy, config.preset.yaw
        # The xy PIDs' outputs are components along the image axes; the body velocity is
        # limited again after mapping.
        self.pid_x = Pid(xy, -config.max_xy_speed_mps, config.max_xy_speed_mps)
        self.pid_y = Pid(xy, -config.max_xy_speed_mps, config.max_xy_speed_mps)
        self.pid_theta = Pid(yaw, -config.max_yaw_rate_radps, config.max_yaw_rate_radps)
        self.state = LandingState.INACTIVE

    # -- lifecycle ----------------------------------------------------------------------------
    def on_activate(self) -> None:
        """Start from TRACK with fresh PIDs (the vehicle has just entered offboard)."""
        self._reset_pids()
        self.state = LandingState.TRACK

    def on_deactivate(self) -> None:
        """Stop: PIDs reset, state INACTIVE (the vehicle left offboard)."""
        self._reset_pids()
        self.state = LandingState.INACTIVE

    def _reset_pids(self) -> None:
        for pid in (self.pid_x, self.pid_y, self.pid_theta):
            pid.reset()

    # -- predicates ---------------------------------------------------------------------------
    def state_fresh(self, inputs: LandingInputs) -> bool:
        """A track state exists, is not ``lost`` and is younger than ``state_timeout_s``."""
        t = inputs.track
        return (t is not None and t.status is not TrackStatus.LOST
                and (inputs.now_ns - t.stamp_ns) / NS_PER_S <= self.config.state_timeout_s)

    def telemetry_fresh(self, inputs: LandingInputs) -> bool:
        """Telemetry exists and is younger than ``telemetry_timeout_s``."""
        v = inputs.vehicle
        return (v is not None and math.isfinite(v.height_agl_m)
                and (inputs.now_ns - v.stamp_ns) / NS_PER_S <= self.config.telemetry_timeout_s)

    def centred(self, e_x_px: float, e_y_px: float, tol_px: float) -> bool:
        """Both centring errors below ``tol_px``."""
        return abs(e_x_px) < tol_px and abs(e_y_px) < tol_px

    def square(self, track: TrackInput) -> bool:
        """Eq. 15's condition: ``|O_w - O_h| < square_tol_px``."""
        return abs(track.width_px - track.height_px) < self.config.square_tol_px

    def landing_condition(self, u_z_m: float, e_x_px: float, e_y_px: float,
                          e_theta_rad: float) -> bool:
        """Algorithm 2's landing condition, plus alignment (ours).

        ``u_z <= land_height_m``, centred within ``land_max_error_px`` and aligned within
        ``land_max_heading_error_rad``.
        """
        return (u_z_m <= self.config.land_height_m
                and self.centred(e_x_px, e_y_px, self.config.land_max_error_px)
                and abs(e_theta_rad) < self.config.land_max_heading_error_rad)

    # -- step ---------------------------------------------------------------------------------
    def update(self, dt_s: float, inputs: LandingInputs) -> SetpointCommand:
        """One step per track state.

        Args:
            dt_s: time between this state's stamp and the previous one's [s]; a value <= 0
                (duplicate stamp) repeats the previous PID outputs.
            inputs: the newest track state and telemetry and the clock.
        """
        vehicle = inputs.vehicle
        if not self.telemetry_fresh(inputs):
            if self.state is not LandingState.INACTIVE:
                self.on_deactivate()
            return SetpointCommand(SetpointMode.HOLD, "no fresh telemetry")
        assert vehicle is not None
        if not vehicle.offboard:
            if self.state is not LandingState.INACTIVE:
                self.on_deactivate()
            return SetpointCommand(SetpointMode.HOLD, "vehicle not in offboard")
        if self.state is LandingState.INACTIVE:
            self.on_activate()
        if self.state is LandingState.LAND:
            return SetpointCommand(SetpointMode.LAND, "landing condition met (latched)",
                                   height_target_m=0.0)
        if not self.state_fresh(inputs):
            self.state = LandingState.HOLD
            self._reset_pids()
            return SetpointCommand(SetpointMode.HOLD, self._hold_reason(inputs))
        track = inputs.track
        assert track is not None

        # eq. 13
        e_x = track.image_width_px / 2.0 - track.x_c_px
        e_y = track.image_height_px / 2.0 - track.y_c_px
        e_theta = 0.0 - track.theta_rad
        z_p = vehicle.height_agl_m

        # eq. 14 through the mounting
        scale = self._error_scale(z_p)
        u_x, u_y, u_theta = self._pids(e_x * scale, e_y * scale, e_theta, dt_s)
        vx = -(self._a_x[0] * u_x + self._a_y[0] * u_y)
        vy = -(self._a_x[1] * u_x + self._a_y[1] * u_y)
        limit = self.config.max_xy_speed_mps
        vx, vy = _clamp(vx, limit), _clamp(vy, limit)
        yaw_rate = -self._handedness * u_theta

        # eq. 15 (+ our centring gate), never while coasting
        coasting = track.status is TrackStatus.COASTING
        descend = (not coasting and self.square(track)
                   and self.centred(e_x, e_y, self.config.descend_max_error_px))
        u_z = z_p - self.config.descent_step_m if descend else z_p
        vz = min(max(self.config.descent_gain_per_s * (z_p - u_z), 0.0),
                 self.config.max_descent_mps)

        if not coasting and self.landing_condition(u_z, e_x, e_y, e_theta):
            self.state = LandingState.LAND
            return SetpointCommand(SetpointMode.LAND, f"landing condition: u_z {u_z:.2f} m, "
                                   f"e ({e_x:.1f}, {e_y:.1f}) px", height_target_m=0.0,
                                   e_x_px=e_x, e_y_px=e_y, e_theta_rad=e_theta)
        if descend:
            self.state, mode = LandingState.DESCEND, SetpointMode.DESCEND
            reason = "square and centred"
        else:
            self.state, mode = LandingState.TRACK, SetpointMode.TRACK
            reason = ("coasting: centring on the prediction" if coasting
                      else "centring" if self.square(track) else "not square")
        return SetpointCommand(mode, reason, vx_body_mps=vx, vy_body_mps=vy, vz_body_mps=vz,
                               yaw_rate_radps=yaw_rate, height_target_m=u_z,
                               e_x_px=e_x, e_y_px=e_y, e_theta_rad=e_theta)

    def _error_scale(self, height_m: float) -> float:
        if not self.config.height_scaled_gains:
            return 1.0
        return max(height_m, self.config.min_scale_height_m) / self.config.reference_height_m

    def _pids(self, e_x: float, e_y: float, e_theta: float, dt_s: float
              ) -> tuple[float, float, float]:
        pids = (self.pid_x, self.pid_y, self.pid_theta)
        if dt_s <= 0.0 and all(p.primed for p in pids):
            return self.pid_x.output, self.pid_y.output, self.pid_theta.output
        return (self.pid_x.update(e_x, dt_s), self.pid_y.update(e_y, dt_s),
                self.pid_theta.update(e_theta, dt_s))

    def _hold_reason(self, inputs: LandingInputs) -> str:
        t = inputs.track
        if t is None:
            return "no track state yet"
        if t.status is TrackStatus.LOST:
            return "track lost"
        age_s = (inputs.now_ns - t.stamp_ns) / NS_PER_S
        return f"track state stale ({age_s:.2f} s old)"


def _clamp(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)
