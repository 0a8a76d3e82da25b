"""The landing logic: Algorithm 2 of the paper inside a state machine that survives losing the pad.

Pure: plain numbers and enums in, a :class:`SetpointCommand` out; no bus, no settings, no clock.

Phases (:class:`schemas.LandingPhase`; every transition is kept with its reason and published on
each setpoint as ``phase``/``phase_reason``)::

    IDLE --offboard--> SEARCH --tracking--> APPROACH --centred, aligned--> DESCEND
    DESCEND --height <= final_height_m--> FINAL --landing condition--> LANDED (latched)
    APPROACH/DESCEND/FINAL --track not tracking--> COAST --tracking again--> APPROACH
    COAST --not tracking for target_timeout_s (PLD_BTOUT)--> SEARCH (retry k, climbing)
    COAST with max_retries used, or SEARCH for search_timeout_s --> FALLBACK (final action)
    DESCEND/FINAL --off-centre by 1.5 x descend_max_error_px for reapproach_after_s--> APPROACH
    any --no fresh telemetry or not offboard--> IDLE

Laws (paper section IV):

- errors (eq. 13): ``e_x = c_x - x_c'``, ``e_y = c_y - y_c'``, ``e_theta = 0 - theta'`` [px, px,
  rad], where (c_x, c_y) is the principal point the frame carries (``I_w/2, I_h/2`` only when
  the track state has no intrinsics) and (x_c', y_c', theta') is the tracker's (x_c, y_c, theta)
  (eq. 5) de-rotated with the roll and pitch at the frame's stamp (:mod:`.tilt`), i.e. as a
  level camera would see it.
- x/y/yaw PIDs (eq. 14). The image offset of the pad is turned into a body velocity through the
  camera mounting: image +x points along body ``a_x`` and image +y along ``a_y`` (unit vectors in
  the body forward/right plane), ``v_body = -(a_x * PID_x(e_x) + a_y * PID_y(e_y))``. With the
  default mounting (image x = right, image y = back) that is ``vx = +PID_y(e_y)``,
  ``vy = -PID_x(e_x)``. ``yaw_rate = -s * PID_theta(e_theta)`` with s = +1 for a proper (not
  mirrored) mounting, so the vehicle turns towards the pad's orientation.
- height scaling (per preset): a pixel error at height h is a metric offset ``e * h / fx``; the
  xy PIDs are fed ``e * h / h_ref`` so the loop gain in metres does not grow as the vehicle
  descends.
- height Z_p (:meth:`LandingController.measured_height`): the downward rangefinder times
  cos(roll) cos(pitch) when the telemetry has one; else, while tracking with intrinsics and a
  known ``pad_size_m``, ``sqrt(fx fy) * pad_size_m / sqrt(O_w O_h)``; else the local frame's
  height above home. Every setpoint says which (``height_source``).
- descent (eq. 15, ON/OFF, DESCEND and FINAL only, and only while ``tracking``):
  ``u_z = Z_p - Z_f`` if ``|O_w - O_h| < square_tol_px``, the centring error is below
  ``descend_max_error_px`` and ``Z_p > land_height_m`` (Algorithm 2), else ``u_z = Z_p``. Ours:
  tracking, centred and above ``land_height_m`` but not square for ``square_timeout_s``, the
  squareness is waived for as long as that lasts (the setpoint's reason says so). The
  down velocity is ``k_z (Z_p - u_z)`` (or ``Z_f / dt`` for a per-frame law), bounded by
  ``max_descent_mps`` (``final_descent_mps`` in FINAL).
- landing condition (Algorithm 2, FINAL only): tracking, ``Z_p <= land_height_m`` (measured,
  the paper's 0.2 m by default), ``|e_x|, |e_y| < land_max_error_px`` and, ours,
  ``|e_theta| < land_max_heading_error_rad`` → LAND, latched until deactivation.
- loss: COAST follows the tracker's prediction (``coasting``) at constant height, or holds
  (``lost``/stale); after ``target_timeout_s`` it climbs (SEARCH) towards the height at which
  the last known pad position fits the field of view (capped at ``search_height_m``) while
  flying towards that position; at most ``max_retries`` times, then the final action.

- touchdown (LANDED): ``touchdown`` ``autopilot`` sends LAND (the autopilot's land);
  ``offboard`` keeps OFFBOARD, descending at ``touchdown_descent_mps`` (centring while the pad
  is tracked, else zero horizontal velocity) until the autopilot's land detector disarms.

Required inputs: fresh telemetry (within ``telemetry_timeout_s``) in offboard, else IDLE. A
descent is commanded only while the newest track state is fresh and ``tracking``, or once the
landing condition (met on such a state) latched LANDED with ``touchdown`` ``offboard``; no
input that the schemas accept makes :meth:`LandingController.update` raise (out-of-range numbers are
clamped and the clamp counted in :attr:`LandingController.clamped`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

from schemas import HeightSource, LandingPhase, SetpointMode, TrackStatus
from schemas.angles import fold_angle
from services.controller.pid import Pid
from services.controller.presets import GainPreset
from services.controller.tilt import AttitudeHistory, Intrinsics, level_measurement, mounting_matrix
from services.controller.velocity_observer import VelocityObserver

NS_PER_S = 1e9
AXES: dict[str, tuple[float, float]] = {  # body (forward, right) unit vector of each name
    "forward": (1.0, 0.0), "back": (-1.0, 0.0), "right": (0.0, 1.0), "left": (0.0, -1.0)}
MAX_HEIGHT_M = 1000.0  # [m] heights are clamped into [0, MAX_HEIGHT_M]
MAX_ERROR_PX = 1e5  # [px] image errors are clamped to +-this
MAX_OFFSET_M = 1e4  # [m] pad offsets beyond this are not believed
REAPPROACH_FACTOR = 1.5  # off-centre by this x descend_max_error_px: back to APPROACH
FIT_MARGIN_PX = 20.0  # [px] the pad must fit this far inside the image edges
CLIMB_GAIN_PER_S = 1.0  # [1/s] climb velocity = gain * remaining height, bounded
SEARCH_XY_GAIN_PER_S = 0.5  # [1/s] velocity towards the last known pad position
HEIGHT_TOL_M = 0.05  # [m] within this of the search target counts as there
MIN_OFFSET_HEIGHT_M = 0.1  # [m] the camera offset's image shift is computed at least this high
DEFAULT_FRAME_S = 0.05  # [s] frame period assumed for a per-frame descent before any dt


class Touchdown(StrEnum):
    """How the vehicle gets from the landing condition to the ground."""

    # NAV_LAND: the autopilot lands where its position estimate says the vehicle is. PX4 SIH's
    # estimate drifted 0.2-0.3 m from the truth in those seconds, and the vehicle with it.
    AUTOPILOT = "autopilot"
    # Stay in OFFBOARD: descend at touchdown_descent_mps, centring on the image while the pad
    # is tracked, else zero horizontal velocity, until the autopilot's land detector disarms
    # (PX4 does this in OFFBOARD too: MulticopterLandDetector needs a commanded descent, and
    # commander's COM_DISARM_LAND auto-disarm is not tied to a mode).
    OFFBOARD = "offboard"


class FinalAction(StrEnum):
    """What to do when the retries or the search time are used up (cf. ArduPilot PLND_STRICT)."""

    LAND = "land"  # the autopilot's land where the vehicle is (PLND_STRICT 0, PX4's fallback)
    HOLD = "hold"  # hover and wait for the pilot (PLND_STRICT 2: never land off the pad)
    RTL = "rtl"  # the autopilot's return to launch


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


# Phases whose velocities are relative to the pad: the observer's correction is added there.
OBSERVED_PHASES = (LandingPhase.APPROACH, LandingPhase.DESCEND, LandingPhase.FINAL,
                   LandingPhase.COAST, LandingPhase.LANDED)


@dataclass(frozen=True)
class LandingConfig:
    """Everything the landing logic needs, in plain numbers (built from the settings).

    The PX4/ArduPilot parameter each one is modelled on is named in the settings
    (:mod:`.settings`).
    """

    preset: GainPreset
    max_descent_mps: float = 0.5
    final_descent_mps: float = 0.2
    max_climb_mps: float = 0.5
    descend_max_error_px: float = 60.0
    descend_max_heading_error_rad: float = 0.15
    reapproach_after_s: float = 0.5
    # [s] tracking, centred and above the land height, yet not square this long: eq. 15's
    # squareness is waived (0: never). A pad whose track never looks square (a template
    # locked at a slightly wrong shape, a pad not square from above) otherwise holds the
    # height for ever; tilt is de-rotated before the centring errors either way.
    square_timeout_s: float = 5.0
    final_height_m: float = 1.0
    land_max_error_px: float = 20.0
    land_max_heading_error_rad: float = 0.05
    state_timeout_s: float = 0.5
    telemetry_timeout_s: float = 0.5
    reference_height_m: float = 4.0
    min_scale_height_m: float = 0.3  # [m] heights below this scale like this one
    image_x_axis: str = "right"
    image_y_axis: str = "back"
    tilt_compensation: bool = True
    # [m] the camera in the body frame (forward, right, down), PX4's LTEST_SENS_POS_X/Y/Z: the
    # vehicle centre, not the camera, is brought over the pad
    camera_position_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_history_s: float = 1.0
    use_rangefinder: bool = True
    use_pad_size: bool = True
    pad_size_m: float | None = 1.0
    target_timeout_s: float = 1.5  # PLD_BTOUT / PLND_TIMEOUT
    search_height_m: float = 10.0  # PLD_SRCH_ALT
    search_min_climb_m: float = 0.5
    search_timeout_s: float = 10.0  # PLD_SRCH_TOUT
    climb_on_start: bool = False
    max_retries: int = 3  # PLD_MAX_SRCH / PLND_RET_MAX
    final_action: FinalAction = FinalAction.LAND  # PLND_STRICT
    final_approach_height_m: float = 0.0  # PLD_FAPPR_ALT: lost below it in FINAL -> land
    land_when_overfilled: bool = False  # lost in FINAL right after the pad overfilled the view
    land_visible_fraction: float = 0.75  # FINAL lands (centred, aligned) below this much in view
    # centring tolerance of that landing: the track is about to be lost, and a landing decided
    # on it beats a blind one after the loss
    land_overfill_error_px: float = 40.0
    touchdown: Touchdown = Touchdown.AUTOPILOT  # after the landing condition (LANDED)
    touchdown_descent_mps: float = 0.5  # [m/s] touchdown OFFBOARD's descent
    # Add the autopilot's velocity error over the pad, seen in the image, to the setpoints
    # (:mod:`.velocity_observer`); needs intrinsics and the telemetry's velocity.
    velocity_observer: bool = False
    velocity_observer_tau_s: float = 1.0
    velocity_observer_max_mps: float = 0.5
    # with the observer: the landing condition also needs the vehicle this still over the pad
    land_max_speed_mps: float = 0.05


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
    intrinsics: Intrinsics | None = None


@dataclass(frozen=True)
class VehicleInput:
    """The newest telemetry: stamp, heights, attitude, position and whether in offboard."""

    stamp_ns: int
    height_agl_m: float  # -z of the local frame [m]
    offboard: bool
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    rangefinder_m: float | None = None
    north_mps: float | None = None  # the autopilot's estimated velocity
    east_mps: float | None = None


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
    there was no usable state). ``phase``/``phase_reason``: the state machine's phase and why it
    was entered; ``height_m``/``height_source``: the height used.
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
    phase: LandingPhase = LandingPhase.IDLE
    phase_reason: str = ""
    height_m: float | None = None
    height_source: HeightSource | None = None
    retries: int = 0
    track_status: TrackStatus | None = None


@dataclass(frozen=True)
class Errors:
    """Eq. 13's errors of one track state, after tilt compensation [px, px, rad]."""

    e_x_px: float
    e_y_px: float
    e_theta_rad: float
    cx_px: float
    cy_px: float


class LandingController:
    """Algorithm 2 with search, coast and retry; see the module docstring for the laws.

    Args:
        config: gains, limits, tolerances, timeouts, camera mounting and loss behaviour.

    Raises:
        ValueError: a bad mounting (see :func:`mounting`) or non-positive limits.
    """

    def __init__(self, config: LandingConfig) -> None:
        self.config = config
        p = config.preset
        self._a_x, self._a_y, self._handedness = mounting(config.image_x_axis,
                                                         config.image_y_axis)
        self._m = mounting_matrix(self._a_x, self._a_y)
        # The xy PIDs' outputs are components along the image axes; the body velocity is
        # limited again after mapping.
        self.pid_x = Pid(p.x, -p.max_xy_speed_mps, p.max_xy_speed_mps)
        self.pid_y = Pid(p.y, -p.max_xy_speed_mps, p.max_xy_speed_mps)
        self.pid_theta = Pid(p.yaw, -p.max_yaw_rate_radps, p.max_yaw_rate_radps)
        self.attitudes = AttitudeHistory(config.attitude_history_s)
        self.observer = VelocityObserver(config.velocity_observer_tau_s,
                                         config.velocity_observer_max_mps)
        self.phase = LandingPhase.IDLE
        self.phase_reason = "not started"
        self.transitions: list[tuple[int, LandingPhase, str]] = []  # (now_ns, phase, reason)
        self.clamped = 0  # inputs clamped into range so far
        self.retries = 0
        self._now_ns = 0
        self._entered_ns = 0
        self._pad_ne_m: tuple[float, float] | None = None  # last known pad (north, east)
        self._search_target_m: float | None = None
        self._last_dt_s = DEFAULT_FRAME_S
        self._off_centre_since_ns: int | None = None
        self._not_square_since_ns: int | None = None  # otherwise ready to descend since
        self._clipped_last = False  # the newest tracking state's pad overfilled the view

    @property
    def state(self) -> LandingPhase:
        """The phase (the name users of the earlier ``LandingState`` read)."""
        return self.phase

    # -- lifecycle ----------------------------------------------------------------------------
    def on_activate(self) -> None:
        """Start a landing (the vehicle has just entered offboard).

        Fresh PIDs, no retries, no known pad; phase SEARCH.
        """
        self._reset_pids()
        self.retries = 0
        self._pad_ne_m = None
        self._search_target_m = None
        self._clipped_last = False
        self.observer.reset()
        self._go(LandingPhase.SEARCH, "activated: vehicle in offboard")

    def on_deactivate(self, reason: str) -> None:
        """Stop: PIDs reset, IDLE (the vehicle left offboard or telemetry went stale)."""
        self._reset_pids()
        self._go(LandingPhase.IDLE, reason)

    def add_attitude(self, stamp_ns: int, roll_rad: float, pitch_rad: float) -> None:
        """Record one telemetry attitude for tilt compensation at later frames' stamps."""
        self.attitudes.add(stamp_ns, roll_rad, pitch_rad)

    def _reset_pids(self) -> None:
        for pid in (self.pid_x, self.pid_y, self.pid_theta):
            pid.reset()

    def _go(self, phase: LandingPhase, reason: str) -> None:
        self.phase, self.phase_reason = phase, reason
        self._off_centre_since_ns = None
        self._not_square_since_ns = None
        self._entered_ns = self._now_ns
        self.transitions.append((self._now_ns, phase, reason))
        del self.transitions[:-64]

    def _in_phase_s(self) -> float:
        return (self._now_ns - self._entered_ns) / NS_PER_S

    # -- predicates ---------------------------------------------------------------------------
    def state_fresh(self, inputs: LandingInputs) -> bool:
        """A track state exists, is not ``lost`` and is younger than ``state_timeout_s``."""
        t = inputs.track
        return (t is not None and t.status is not TrackStatus.LOST
                and (inputs.now_ns - t.stamp_ns) / NS_PER_S <= self.config.state_timeout_s)

    def tracking(self, inputs: LandingInputs) -> bool:
        """The track state is fresh and ``tracking`` (the only state a descent may use)."""
        return self.state_fresh(inputs) and inputs.track is not None and (
            inputs.track.status is TrackStatus.TRACKING)

    def telemetry_fresh(self, inputs: LandingInputs) -> bool:
        """Telemetry exists and is younger than ``telemetry_timeout_s``."""
        v = inputs.vehicle
        return (v is not None and math.isfinite(v.height_agl_m)
                and (inputs.now_ns - v.stamp_ns) / NS_PER_S <= self.config.telemetry_timeout_s)

    def centred(self, e: Errors, tol_px: float) -> bool:
        """Both centring errors below ``tol_px``."""
        return abs(e.e_x_px) < tol_px and abs(e.e_y_px) < tol_px

    def aligned(self, e: Errors, tol_rad: float) -> bool:
        """Heading error below ``tol_rad``."""
        return abs(e.e_theta_rad) < tol_rad

    def square(self, track: TrackInput) -> bool:
        """Eq. 15's condition: ``|O_w - O_h| < square_tol_px``."""
        return abs(track.width_px - track.height_px) < self.config.preset.descent.square_tol_px

    def visible_fraction(self, track: TrackInput) -> float:
        """The part of the tracked pad's quad (a rotated rectangle) inside the image, 0-1.

        Below 1 the pad overfills the view: eq. 15's squareness then says nothing about being
        level over the pad (the quad is the detector's extrapolation past the edges, and
        perspective on the part in view), so FINAL descends on centring alone, and losing the
        pad there is expected, not a failure.
        """
        c, s = math.cos(track.theta_rad), math.sin(track.theta_rad)
        hw, hh = track.width_px / 2.0, track.height_px / 2.0
        quad = [(track.x_c_px + c * u - s * v, track.y_c_px + s * u + c * v)
                for u, v in ((-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh))]
        area = _polygon_area(quad)
        if not area > 0.0:
            return 0.0
        inside = _clip_to_rect(quad, float(track.image_width_px), float(track.image_height_px))
        return min(_polygon_area(inside) / area, 1.0)

    def landing_condition(self, height_m: float, e: Errors, visible: float = 1.0) -> bool:
        """Algorithm 2's landing condition on the measured height, plus alignment (ours).

        Also (ours) when less than ``land_visible_fraction`` of the pad is in view (``visible``,
        :meth:`visible_fraction`): the detector is about to lose it, and the decision is better
        taken on a tracking state than on a lost one. 0.75 (0.31 m for a 1 m pad with the
        default camera), not 0.5 (0.26 m): a pad whose detail is fine text (a screenshot) was
        tracked to 0.32 m only, and landed after 2.75 retries a trial 10.4 cm off at 0.5,
        1.8 cm off with 0.25 at 0.75 (4 trials); the drawn pads landed as before (1.48 against
        1.51 cm, 10 trials). Centred then within ``land_overfill_error_px`` (40 px: at most
        6 cm at 0.31 m with the default camera, f = 205 px), since waiting for 20 px in wind
        ended in the loss.
        """
        c = self.config
        if visible < c.land_visible_fraction:
            tolerance_px = max(c.land_max_error_px, c.land_overfill_error_px)
        elif height_m <= c.preset.descent.land_height_m:
            tolerance_px = c.land_max_error_px
        else:
            return False
        if c.velocity_observer and c.land_max_speed_mps > 0:
            speed = self.observer.relative_speed_mps()
            if speed is None or speed > c.land_max_speed_mps:
                return False
        return self.centred(e, tolerance_px) and self.aligned(e, c.land_max_heading_error_rad)

    def off_centre_too_long(self) -> bool:
        """Off-centre by REAPPROACH_FACTOR x descend_max_error_px for reapproach_after_s."""
        since = self._off_centre_since_ns
        return since is not None and (self._now_ns - since) / NS_PER_S >= (
            self.config.reapproach_after_s)

    def coast_expired(self) -> bool:
        """Not tracking for longer than ``target_timeout_s`` (PLD_BTOUT)."""
        return self._in_phase_s() > self.config.target_timeout_s

    def search_expired(self) -> bool:
        """Searching for longer than ``search_timeout_s`` (PLD_SRCH_TOUT)."""
        return self._in_phase_s() > self.config.search_timeout_s

    def retries_left(self) -> bool:
        """Fewer than ``max_retries`` re-acquisition attempts used."""
        return self.retries < self.config.max_retries

    # -- measurements -------------------------------------------------------------------------
    def _clamp_count(self, value: float, lo: float, hi: float) -> float:
        if not math.isfinite(value):
            self.clamped += 1
            return lo
        if value < lo or value > hi:
            self.clamped += 1
            return min(max(value, lo), hi)
        return value

    def measured_height(self, vehicle: VehicleInput, track: TrackInput | None, tracking: bool,
                        roll_rad: float, pitch_rad: float) -> tuple[float, HeightSource]:
        """Z_p and where it came from: rangefinder, else pad size, else the local frame."""
        c = self.config
        if c.use_rangefinder and vehicle.rangefinder_m is not None:
            h = vehicle.rangefinder_m * math.cos(roll_rad) * math.cos(pitch_rad)
            return self._clamp_count(h, 0.0, MAX_HEIGHT_M), HeightSource.RANGEFINDER
        if (c.use_pad_size and tracking and track is not None and track.intrinsics is not None
                and c.pad_size_m is not None):
            side_sq = track.width_px * track.height_px
            if math.isfinite(side_sq) and side_sq > 1.0:
                k = track.intrinsics
                h = math.sqrt(k.fx_px * k.fy_px) * c.pad_size_m / math.sqrt(side_sq)
                return self._clamp_count(h, 0.0, MAX_HEIGHT_M), HeightSource.PAD_SIZE
        return (self._clamp_count(vehicle.height_agl_m, 0.0, MAX_HEIGHT_M),
                HeightSource.LOCAL_FRAME)

    def errors(self, track: TrackInput, roll_rad: float, pitch_rad: float,
               height_m: float | None = None) -> Errors:
        """Eq. 13 on the tilt-compensated measurement.

        The reference is the principal point, moved to where the level camera sees the ground
        point below the vehicle centre when the camera sits off it (``camera_position_frd_m``,
        which needs intrinsics and ``height_m``): 5 cm at 0.4 m is 26 px with a 2 rad view.
        """
        k = track.intrinsics
        if k is None:
            cx, cy = track.image_width_px / 2.0, track.image_height_px / 2.0
        else:
            cx, cy = k.cx_px, k.cy_px
            fwd, right = self.config.camera_position_frd_m[:2]
            if (fwd or right) and height_m is not None and math.isfinite(height_m):
                h = max(height_m, MIN_OFFSET_HEIGHT_M)
                # the vehicle centre lies at (-fwd, -right) from the camera, h below it
                cx += k.fx_px * -(fwd * self._a_x[0] + right * self._a_x[1]) / h
                cy += k.fy_px * -(fwd * self._a_y[0] + right * self._a_y[1]) / h
        lim = MAX_ERROR_PX
        x = self._clamp_count(track.x_c_px, cx - lim, cx + lim)
        y = self._clamp_count(track.y_c_px, cy - lim, cy + lim)
        theta = self._clamp_count(track.theta_rad, -math.pi, math.pi)
        if self.config.tilt_compensation and k is not None:
            level = level_measurement(x, y, theta, roll_rad, pitch_rad, k, self._m)
            if level is not None and all(math.isfinite(v) for v in level):
                x, y, theta = level
            else:  # above the level horizon, or degenerate intrinsics: uncompensated
                self.clamped += 1
        e_x = self._clamp_count(cx - x, -lim, lim)
        e_y = self._clamp_count(cy - y, -lim, lim)
        return Errors(e_x, e_y, -float(fold_angle(theta)), cx, cy)

    # -- step ---------------------------------------------------------------------------------
    def update(self, dt_s: float, inputs: LandingInputs) -> SetpointCommand:
        """One step per track state.

        Args:
            dt_s: time between this state's stamp and the previous one's [s]; a value <= 0
                (duplicate stamp) repeats the previous PID outputs.
            inputs: the newest track state and telemetry and the clock.
        """
        self._now_ns = inputs.now_ns
        if math.isfinite(dt_s) and dt_s > 0.0:
            self._last_dt_s = dt_s
        else:
            dt_s = 0.0
        vehicle = inputs.vehicle
        if not self.telemetry_fresh(inputs) or vehicle is None:
            why = ("no fresh telemetry (none yet)" if vehicle is None else
                   f"no fresh telemetry (newest {(inputs.now_ns - vehicle.stamp_ns) / NS_PER_S:.2f}"
                   f" s old, height {vehicle.height_agl_m:.2f} m)")
            if self.phase is not LandingPhase.IDLE:
                self.on_deactivate(why)
            return self._command(SetpointMode.HOLD, why, inputs)
        if not vehicle.offboard:
            if self.phase is not LandingPhase.IDLE:
                self.on_deactivate("vehicle not in offboard")
            return self._command(SetpointMode.HOLD, "vehicle not in offboard", inputs)
        if self.phase is LandingPhase.IDLE:
            self.on_activate()
        self.add_attitude(vehicle.stamp_ns, vehicle.roll_rad, vehicle.pitch_rad)

        track = inputs.track
        tracking = self.tracking(inputs)
        attitude = self.attitudes.at(track.stamp_ns) if track is not None else None
        roll, pitch = attitude if attitude is not None else (vehicle.roll_rad, vehicle.pitch_rad)
        height_m, source = self.measured_height(vehicle, track, tracking, roll, pitch)
        e = self.errors(track, roll, pitch, height_m) if (track is not None
                                                and self.state_fresh(inputs)) else None
        visible = 1.0
        if tracking and e is not None and track is not None:
            offset = self._pad_offset_ne_m(vehicle, track, e, height_m)
            self._remember_pad(vehicle, offset)
            visible = self.visible_fraction(track)
            self._clipped_last = visible < 1.0
            self._observe_velocity(vehicle, track, offset)
        else:
            self.observer.gap()
        ctx = _Step(inputs, vehicle, track, tracking, e, height_m, source, dt_s, visible)

        self._transition(ctx)
        return self._act(ctx)

    def _transition(self, s: _Step) -> None:
        """Move between phases; one step may chain (SEARCH -> APPROACH -> DESCEND -> FINAL)."""
        c = self.config
        phase = self.phase
        if phase in (LandingPhase.LANDED, LandingPhase.FALLBACK):
            return
        if phase is LandingPhase.SEARCH and not s.tracking:
            if self.search_expired():
                self._go(LandingPhase.FALLBACK, f"search timed out after "
                         f"{c.search_timeout_s:.1f} s: {c.final_action.value}")
            return
        if phase is LandingPhase.SEARCH:  # and tracking: continue as APPROACH
            self._reset_pids()
            self._go(LandingPhase.APPROACH, "pad acquired" if self.retries == 0 else
                     f"pad re-acquired (retry {self.retries} of {c.max_retries})")
        elif phase is LandingPhase.COAST and s.tracking:
            self._reset_pids()
            self._go(LandingPhase.APPROACH, f"pad re-acquired after coasting "
                     f"{self._in_phase_s():.2f} s")
        elif phase is LandingPhase.COAST:
            if self.coast_expired():
                if not self.retries_left():
                    self._go(LandingPhase.FALLBACK, f"pad lost {self.retries + 1} times "
                             f"(max_retries {c.max_retries}): {c.final_action.value}")
                else:
                    self.retries += 1
                    self._reset_pids()
                    self._search_target_m = self.fit_height(s)
                    self._go(LandingPhase.SEARCH, f"pad not seen for {c.target_timeout_s:.1f} s:"
                             f" climbing to {self._search_target_m:.1f} m, retry "
                             f"{self.retries} of {c.max_retries}")
            return
        # APPROACH, DESCEND, FINAL: they need a tracking state
        phase = self.phase
        if not s.tracking:
            if (phase is LandingPhase.FINAL and s.height_m <= c.final_approach_height_m):
                self._go(LandingPhase.LANDED, f"pad lost at {s.height_m:.2f} m, below the final"
                         f" approach height {c.final_approach_height_m:.2f} m: land")
                return
            if phase is LandingPhase.FINAL and self._clipped_last and c.land_when_overfilled:
                self._go(LandingPhase.LANDED, f"pad lost at {s.height_m:.2f} m after it "
                         f"overfilled the view: land")
                return
            self._go(LandingPhase.COAST, f"track {self._track_word(s)}: coasting at "
                     f"{s.height_m:.2f} m, no descent")
            return
        e = s.errors
        assert e is not None
        if phase is LandingPhase.APPROACH:
            if self.centred(e, c.descend_max_error_px) and self.aligned(
                    e, c.descend_max_heading_error_rad):
                self._go(LandingPhase.DESCEND, f"centred ({e.e_x_px:.0f}, {e.e_y_px:.0f}) px and "
                         f"aligned ({math.degrees(e.e_theta_rad):.1f} deg)")
            else:
                return
        if self.centred(e, REAPPROACH_FACTOR * c.descend_max_error_px):
            self._off_centre_since_ns = None
        elif self._off_centre_since_ns is None:
            self._off_centre_since_ns = self._now_ns  # eq. 15's gate already holds height
        if self.off_centre_too_long():
            self._go(LandingPhase.APPROACH, f"off-centre ({e.e_x_px:.0f}, {e.e_y_px:.0f}) px "
                     f"for {c.reapproach_after_s:.1f} s: height held")
            return
        if self.phase is LandingPhase.DESCEND and s.height_m <= c.final_height_m:
            self._go(LandingPhase.FINAL, f"height {s.height_m:.2f} m ({s.source.value}) <= "
                     f"{c.final_height_m:.2f} m")
        if self.phase is LandingPhase.FINAL and self.landing_condition(s.height_m, e, s.visible):
            self._go(LandingPhase.LANDED, f"landing condition: {s.height_m:.2f} m "
                     f"({s.source.value}), e ({e.e_x_px:.1f}, {e.e_y_px:.1f}) px, "
                     f"{math.degrees(e.e_theta_rad):.1f} deg, "
                     f"{s.visible:.0%} of the pad in view")

    def _act(self, s: _Step) -> SetpointCommand:
        """The command of the current phase."""
        c = self.config
        phase = self.phase
        if phase is LandingPhase.LANDED:
            if c.touchdown is Touchdown.OFFBOARD:
                vx = vy = yaw_rate = 0.0
                if s.tracking and s.errors is not None:
                    vx, vy, yaw_rate = self._centre(s)
                return self._command(SetpointMode.DESCEND, "touchdown in OFFBOARD, "
                                     + ("centring on the pad" if s.tracking else
                                        "zero horizontal velocity"), s, vx, vy,
                                     c.touchdown_descent_mps, yaw_rate, height_target_m=0.0)
            return self._command(SetpointMode.LAND, "landing: handed over to the autopilot", s,
                                 height_target_m=0.0)
        if phase is LandingPhase.FALLBACK:
            mode = {FinalAction.LAND: SetpointMode.LAND, FinalAction.HOLD: SetpointMode.HOLD,
                    FinalAction.RTL: SetpointMode.RTL}[c.final_action]
            return self._command(mode, f"final action {c.final_action.value}", s)
        if phase is LandingPhase.SEARCH:
            return self._search(s)
        if phase is LandingPhase.COAST:
            if s.errors is None or s.track is None:  # lost or stale: hold
                self._reset_pids()
                return self._command(SetpointMode.HOLD, f"track {self._track_word(s)}: hold", s)
            vx, vy, yaw_rate = self._centre(s)
            return self._command(SetpointMode.TRACK, "coasting: centring on the prediction", s,
                                 vx, vy, 0.0, yaw_rate, height_target_m=s.height_m)
        # APPROACH, DESCEND, FINAL (tracking, by _transition)
        assert s.track is not None and s.errors is not None
        vx, vy, yaw_rate = self._centre(s)
        if phase is LandingPhase.APPROACH:
            return self._command(SetpointMode.TRACK, "centring and aligning", s, vx, vy, 0.0,
                                 yaw_rate, height_target_m=s.height_m)
        law = c.preset.descent
        clipped = phase is LandingPhase.FINAL and s.visible < 1.0
        square = clipped or self.square(s.track)
        # Once the pad overfills the view, descend only within the landing tolerance: below
        # that height the pad is soon lost, and the landing condition needs it centred.
        centred = self.centred(s.errors, c.land_max_error_px if clipped
                               else c.descend_max_error_px)
        above = s.height_m > law.land_height_m
        waived = False
        if square or not (s.tracking and centred and above):
            self._not_square_since_ns = None
        elif self._not_square_since_ns is None:
            self._not_square_since_ns = self._now_ns
        elif c.square_timeout_s > 0 and (self._now_ns - self._not_square_since_ns) / NS_PER_S \
                >= c.square_timeout_s:
            square = waived = True
        descend = s.tracking and square and centred and above
        u_z = s.height_m - law.step_m if descend else s.height_m
        rate = law.step_m / self._last_dt_s if law.per_frame else law.gain_per_s * law.step_m
        limit = c.final_descent_mps if phase is LandingPhase.FINAL else c.max_descent_mps
        vz = min(max(rate, 0.0), limit) if descend else 0.0
        reason = ("centred, the pad overfilling the view" if descend and clipped
                  else f"centred, not square for {c.square_timeout_s:.1f} s "
                       f"(|O_w - O_h| {abs(s.track.width_px - s.track.height_px):.1f} px): "
                       "squareness waived" if waived
                  else "square and centred" if descend else "not square" if not square
                  else "off-centre" if not centred else "at the land height, centring")
        return self._command(SetpointMode.DESCEND if descend else SetpointMode.TRACK, reason, s,
                             vx, vy, vz, yaw_rate, height_target_m=u_z)

    def _centre(self, s: _Step) -> tuple[float, float, float]:
        """Eq. 14 through the mounting: (vx, vy, yaw rate)."""
        e = s.errors
        assert e is not None
        scale = self._error_scale(s.height_m)
        u_x, u_y, u_theta = self._pids(e.e_x_px * scale, e.e_y_px * scale, e.e_theta_rad,
                                       s.dt_s)
        vx = -(self._a_x[0] * u_x + self._a_y[0] * u_y)
        vy = -(self._a_x[1] * u_x + self._a_y[1] * u_y)
        limit = self.config.preset.max_xy_speed_mps
        return _clamp(vx, limit), _clamp(vy, limit), -self._handedness * u_theta

    def _search(self, s: _Step) -> SetpointCommand:
        """Climb towards the search target (if any) and fly towards the last known pad."""
        c = self.config
        target = self._search_target_m
        if target is None and c.climb_on_start:
            target = c.search_height_m
        vz = 0.0
        if target is not None and s.height_m < target - HEIGHT_TOL_M:
            vz = -min(CLIMB_GAIN_PER_S * (target - s.height_m), c.max_climb_mps)  # up
        vx = vy = 0.0
        rel = self._pad_body_m(s.vehicle)
        if rel is not None:
            limit = c.preset.max_xy_speed_mps
            vx = _clamp(SEARCH_XY_GAIN_PER_S * rel[0], limit)
            vy = _clamp(SEARCH_XY_GAIN_PER_S * rel[1], limit)
        what = (f"climbing to {target:.1f} m" if vz < 0.0 else "holding height")
        return self._command(SetpointMode.TRACK if (vz or vx or vy) else SetpointMode.HOLD,
                             f"searching: {what}", s, vx, vy, vz, 0.0,
                             height_target_m=target if target is not None else s.height_m)

    # -- the last known pad -------------------------------------------------------------------
    def _pad_offset_ne_m(self, vehicle: VehicleInput, track: TrackInput, e: Errors,
                         height_m: float) -> tuple[float, float] | None:
        """The pad's (north, east) offset from the vehicle for this state (needs intrinsics)."""
        k = track.intrinsics
        if k is None:
            return None
        # level camera offset of the pad [m]: image (x, y) = -(e_x, e_y) * h / f
        cam_x, cam_y = -e.e_x_px * height_m / k.fx_px, -e.e_y_px * height_m / k.fy_px
        fwd = self._a_x[0] * cam_x + self._a_y[0] * cam_y
        right = self._a_x[1] * cam_x + self._a_y[1] * cam_y
        if not (math.isfinite(fwd) and math.isfinite(right)) or abs(fwd) + abs(right) >= (
                MAX_OFFSET_M):
            return None
        cy, sy = math.cos(vehicle.yaw_rad), math.sin(vehicle.yaw_rad)
        return cy * fwd - sy * right, sy * fwd + cy * right

    def _remember_pad(self, vehicle: VehicleInput, offset: tuple[float, float] | None) -> None:
        """The pad's (north, east) from this tracking state's offset (None: not known)."""
        if offset is None:
            return
        north, east = vehicle.north_m + offset[0], vehicle.east_m + offset[1]
        if math.isfinite(north) and math.isfinite(east):
            self._pad_ne_m = (north, east)

    def _observe_velocity(self, vehicle: VehicleInput, track: TrackInput,
                          offset: tuple[float, float] | None) -> None:
        """Feed the velocity observer one tracked frame (when it is configured)."""
        if not self.config.velocity_observer or vehicle.north_mps is None \
                or vehicle.east_mps is None:
            return
        if offset is None:
            self.observer.gap()
            return
        self.observer.update(track.stamp_ns, offset, (vehicle.north_mps, vehicle.east_mps))

    def _pad_body_m(self, vehicle: VehicleInput) -> tuple[float, float] | None:
        """The last known pad relative to the vehicle now, body (forward, right) [m]."""
        if self._pad_ne_m is None:
            return None
        dn, de = self._pad_ne_m[0] - vehicle.north_m, self._pad_ne_m[1] - vehicle.east_m
        cy, sy = math.cos(vehicle.yaw_rad), math.sin(vehicle.yaw_rad)
        fwd, right = cy * dn + sy * de, -sy * dn + cy * de
        if not (math.isfinite(fwd) and math.isfinite(right)) or abs(fwd) + abs(right) > (
                MAX_OFFSET_M):
            return None
        return fwd, right

    def fit_height(self, s: _Step) -> float:
        """The height at which the last known pad fits the field of view [m].

        At least ``search_min_climb_m`` above the current height (the pad that should be in
        view is not seen: a wider view helps), at most search_height_m (or the current height
        if higher); search_height_m when it cannot be computed (no known pad position or no
        intrinsics).
        """
        c = self.config
        rel = self._pad_body_m(s.vehicle)
        k = s.track.intrinsics if s.track is not None else None
        if rel is None or k is None or s.track is None:
            return max(c.search_height_m, s.height_m)
        cam_x = self._a_x[0] * rel[0] + self._a_x[1] * rel[1]  # along image x [m]
        cam_y = self._a_y[0] * rel[0] + self._a_y[1] * rel[1]
        radius_m = (c.pad_size_m or 0.0) * math.sqrt(0.5)  # corner of a turned pad
        half_x = min(k.cx_px, s.track.image_width_px - k.cx_px) - FIT_MARGIN_PX
        half_y = min(k.cy_px, s.track.image_height_px - k.cy_px) - FIT_MARGIN_PX
        if half_x <= 0.0 or half_y <= 0.0:
            return max(c.search_height_m, s.height_m)
        need = max(k.fx_px * (abs(cam_x) + radius_m) / half_x,
                   k.fy_px * (abs(cam_y) + radius_m) / half_y)
        return min(max(need, s.height_m + c.search_min_climb_m),
                   max(c.search_height_m, s.height_m))

    # -- helpers ------------------------------------------------------------------------------
    def _command(self, mode: SetpointMode, reason: str, s: _Step | LandingInputs,
                 vx: float = 0.0, vy: float = 0.0, vz: float = 0.0, yaw_rate: float = 0.0,
                 height_target_m: float | None = None) -> SetpointCommand:
        if isinstance(s, LandingInputs):
            track = s.track
            return SetpointCommand(mode, reason, phase=self.phase, phase_reason=self.phase_reason,
                                   retries=self.retries,
                                   track_status=track.status if track is not None else None)
        # The invariant, whatever a phase computed; LANDED's touchdown was decided on a
        # tracking state and latched, as NAV_LAND is.
        if vz > 0.0 and not s.tracking and self.phase is not LandingPhase.LANDED:
            vz, mode = 0.0, SetpointMode.HOLD if mode is SetpointMode.DESCEND else mode
        e = s.errors
        cmd = SetpointCommand(
            mode, reason, vx, vy, vz, yaw_rate, height_target_m,
            e_x_px=e.e_x_px if e else None, e_y_px=e.e_y_px if e else None,
            e_theta_rad=e.e_theta_rad if e else None, phase=self.phase,
            phase_reason=self.phase_reason, height_m=s.height_m, height_source=s.source,
            retries=self.retries, track_status=s.track.status if s.track else None)
        if mode in (SetpointMode.HOLD, SetpointMode.LAND, SetpointMode.RTL):
            cmd = replace(cmd, vx_body_mps=0.0, vy_body_mps=0.0, vz_body_mps=0.0,
                          yaw_rate_radps=0.0)
        elif self.config.velocity_observer and self.phase in OBSERVED_PHASES:
            c_fwd, c_right = self.observer.body_mps(s.vehicle.yaw_rad)
            limit = self.config.preset.max_xy_speed_mps
            cmd = replace(cmd, vx_body_mps=_clamp(cmd.vx_body_mps + c_fwd, limit),
                          vy_body_mps=_clamp(cmd.vy_body_mps + c_right, limit))
        return cmd

    def _track_word(self, s: _Step) -> str:
        t = s.inputs.track
        if t is None:
            return "none yet"
        if t.status is TrackStatus.LOST:
            return "lost"
        if not self.state_fresh(s.inputs):
            return f"stale ({(s.inputs.now_ns - t.stamp_ns) / NS_PER_S:.2f} s old)"
        return t.status.value

    def _error_scale(self, height_m: float) -> float:
        if not self.config.preset.height_scaled_gains:
            return 1.0
        return max(height_m, self.config.min_scale_height_m) / self.config.reference_height_m

    def _pids(self, e_x: float, e_y: float, e_theta: float, dt_s: float
              ) -> tuple[float, float, float]:
        pids = (self.pid_x, self.pid_y, self.pid_theta)
        if dt_s <= 0.0 and all(p.primed for p in pids):
            return self.pid_x.output, self.pid_y.output, self.pid_theta.output
        if dt_s <= 0.0:
            self._reset_pids()
        # The xy integrals run only once centred (DESCEND, FINAL): they are there for a steady
        # offset near the pad (wind against the autopilot's velocity loop), and winding them
        # up over an approach of 100+ px would overshoot it.
        near = self.phase in (LandingPhase.DESCEND, LandingPhase.FINAL)
        return (self.pid_x.update(e_x, dt_s, near), self.pid_y.update(e_y, dt_s, near),
                self.pid_theta.update(e_theta, dt_s))


@dataclass(frozen=True)
class _Step:
    """What one update measured, shared by the transition and the action."""

    inputs: LandingInputs
    vehicle: VehicleInput
    track: TrackInput | None
    tracking: bool
    errors: Errors | None
    height_m: float
    source: HeightSource
    dt_s: float
    visible: float = 1.0  # the tracked pad's fraction in view (1 when not tracking)


def _clamp(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)


def _polygon_area(points: list[tuple[float, float]]) -> float:
    """Shoelace area of a simple polygon (absolute) [px^2]."""
    n = len(points)
    twice = sum(points[i][0] * points[(i + 1) % n][1] - points[(i + 1) % n][0] * points[i][1]
                for i in range(n))
    return abs(twice) / 2.0


def _clip_to_rect(points: list[tuple[float, float]], width: float, height: float
                  ) -> list[tuple[float, float]]:
    """Sutherland-Hodgman: the convex polygon ``points`` cut to [0, width] x [0, height]."""
    edges = ((0, 0.0, 1.0), (0, width, -1.0), (1, 0.0, 1.0), (1, height, -1.0))
    out = points
    for axis, bound, sign in edges:
        if not out:
            break
        pts, out = out, []
        for i, cur in enumerate(pts):
            prev = pts[i - 1]
            cur_in, prev_in = sign * (cur[axis] - bound) >= 0.0, sign * (prev[axis] - bound) >= 0.0
            if cur_in != prev_in:
                t = (bound - prev[axis]) / (cur[axis] - prev[axis])
                out.append((prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1])))
            if cur_in:
                out.append(cur)
    return out
