"""Sensors of the autopilot: the position estimate (EKF output) and a downward rangefinder.

Pure core (no Zenoh, no settings, no I/O); deterministic from its seed.

Estimator: the autopilot's estimate is truth plus a slow random-walk drift (per axis,
``drift_xy_m_per_sqrt_s`` horizontally, ``drift_z_m_per_sqrt_s`` vertically: after t seconds the
drift has standard deviation drift * sqrt(t)). The autopilot's own position control (LOITER,
AUTO.LAND, takeoff) holds this drifting estimate, :meth:`Estimator.nav_position_ned_m`.
LOCAL_POSITION_NED reports the estimate of ``latency_s`` ago plus white noise
(``position_noise_m``, ``velocity_noise_mps`` per axis), :meth:`Estimator.report`.
Defaults (a GNSS-aided EKF, see :class:`services.sim.scenario.EstimatorConfig`): 50 ms, 2 cm,
3 cm/s, 2 cm/sqrt(s) horizontal drift (about 15 cm after a minute), 1 cm/sqrt(s) vertical.
Optionally (``velocity_bias_mps``, the ``sih-estimator`` scenario) a horizontal velocity error,
first-order Gauss-Markov: the estimate's velocity is truth + bias, its position integrates the
bias, and the autopilot, flying its estimate, truly flies the command minus the bias
(:meth:`Estimator.true_command`).

Rangefinder: the distance from the vehicle along its body down axis to the first surface (the
pad's platform if the ray hits it, else the ground), plus white noise ``noise_m``; readings
outside [``min_m``, ``max_m``] are reported invalid (MAVLink DISTANCE_SENSOR convention: a
distance outside [min_distance, max_distance], here max + 1 cm or min - 1 cm, and
signal_quality 1).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from services.sim.dynamics import VehicleState, VelocityCommand, rotation_ned_from_body

if TYPE_CHECKING:
    from collections.abc import Callable

    from services.sim.scenario import EstimatorConfig, RangefinderConfig


class Estimator:
    """The position estimate: truth + drift, reported late and noisy.

    Args:
        config: the scenario's estimator section.
        seed: an int or :class:`numpy.random.SeedSequence`.
    """

    def __init__(self, config: EstimatorConfig, seed: int | np.random.SeedSequence) -> None:
        self.config = config
        self._rng = np.random.default_rng(seed)
        self.drift_ned_m = np.zeros(3)
        self._sigma_rw = np.array([config.drift_xy_m_per_sqrt_s, config.drift_xy_m_per_sqrt_s,
                                   config.drift_z_m_per_sqrt_s])
        self._drifts = bool(np.any(self._sigma_rw > 0))
        self.velocity_bias_ned_mps = np.zeros(3)  # horizontal only: z stays 0
        self._biased = config.velocity_bias_mps > 0
        if self._biased:  # start in the process's steady state
            self.velocity_bias_ned_mps[:2] = config.velocity_bias_mps * self._rng.standard_normal(2)
        self._history: deque[tuple[float, np.ndarray, np.ndarray]] = deque()

    @property
    def perfect(self) -> bool:
        """Whether the estimate is the truth (no drift, noise or latency)."""
        c = self.config
        return not (self._drifts or c.latency_s or c.position_noise_m or c.velocity_noise_mps)

    def step(self, t_s: float, dt_s: float, state: VehicleState) -> None:
        """Advance the drift by ``dt_s`` and record the estimate at ``t_s`` (after the step)."""
        if self._drifts and dt_s > 0:
            self.drift_ned_m = self.drift_ned_m + self._sigma_rw * math.sqrt(dt_s) \
                * self._rng.standard_normal(3)
        if self._biased and dt_s > 0:
            # Gauss-Markov: exact discretisation, stationary std velocity_bias_mps
            c = self.config
            a = math.exp(-dt_s / c.velocity_bias_tau_s)
            b = self.velocity_bias_ned_mps
            b[:2] = a * b[:2] + c.velocity_bias_mps * math.sqrt(1.0 - a * a) \
                * self._rng.standard_normal(2)
            self.drift_ned_m = self.drift_ned_m + b * dt_s
        if self.config.latency_s > 0:
            self._history.append((t_s, state.position_ned_m + self.drift_ned_m,
                                  state.velocity_ned_mps + self.velocity_bias_ned_mps))
            while len(self._history) > 1 and self._history[1][0] <= t_s - self.config.latency_s:
                self._history.popleft()

    def true_command(self, cmd: VelocityCommand, yaw_rad: float) -> VelocityCommand:
        """What the vehicle truly flies when the autopilot tracks ``cmd`` on its estimate.

        The autopilot drives its estimated velocity (truth + bias) to the command, so the true
        velocity it reaches is the command minus the bias.
        """
        if not self._biased:
            return cmd
        b_n, b_e = float(self.velocity_bias_ned_mps[0]), float(self.velocity_bias_ned_mps[1])
        if cmd.body:  # forward/right: the bias rotated by -yaw
            c, s = math.cos(yaw_rad), math.sin(yaw_rad)
            b_n, b_e = c * b_n + s * b_e, -s * b_n + c * b_e
        return dataclasses.replace(cmd, vx_mps=cmd.vx_mps - b_n, vy_mps=cmd.vy_mps - b_e)

    def nav_position_ned_m(self, state: VehicleState) -> np.ndarray:
        """The position the autopilot believes it is at (truth + drift), a new array."""
        return state.position_ned_m + self.drift_ned_m

    def report(self, t_s: float, state: VehicleState) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) NED for LOCAL_POSITION_NED at ``t_s``: late, noisy, drifting."""
        c = self.config
        if c.latency_s > 0 and self._history:
            # The newest record at or before t - latency (the oldest kept if none is).
            pos, vel = self._history[0][1], self._history[0][2]
            for rec_t, rec_pos, rec_vel in self._history:
                if rec_t > t_s - c.latency_s + 1e-9:
                    break
                pos, vel = rec_pos, rec_vel
        else:
            pos, vel = self.nav_position_ned_m(state), state.velocity_ned_mps \
                + self.velocity_bias_ned_mps
        pos = pos + c.position_noise_m * self._rng.standard_normal(3) if c.position_noise_m \
            else pos.copy()
        vel = vel + c.velocity_noise_mps * self._rng.standard_normal(3) if c.velocity_noise_mps \
            else vel.copy()
        return pos, vel


@dataclass(frozen=True)
class RangeReading:
    """One DISTANCE_SENSOR reading: ``distance_m`` is outside [min_m, max_m] when not ``valid``."""

    distance_m: float
    valid: bool
    min_m: float
    max_m: float
    noise_m: float


class Rangefinder:
    """A downward rangefinder on the body's down axis.

    Args:
        config: the scenario's rangefinder section.
        seed: an int or :class:`numpy.random.SeedSequence`.
        surface_z: (north, east) -> NED down coordinate of the surface there [m].
    """

    def __init__(self, config: RangefinderConfig, seed: int | np.random.SeedSequence,
                 surface_z: Callable[[float, float], float] | None = None) -> None:
        self.config = config
        self._rng = np.random.default_rng(seed)
        self.surface_z = surface_z or (lambda north, east: 0.0)

    def true_distance_m(self, state: VehicleState) -> float:
        """Distance along body down to the surface the ray hits [m] (inf if it points up)."""
        down = rotation_ned_from_body(state.roll_rad, state.pitch_rad, state.yaw_rad)[:, 2]
        if down[2] <= 1e-6:
            return math.inf
        p = state.position_ned_m
        # Where the ray meets the surface under the vehicle, then check that surface there
        # (one refinement step is exact for piecewise-flat surfaces the ray does not graze).
        z = self.surface_z(float(p[0]), float(p[1]))
        for _ in range(2):
            t = (z - float(p[2])) / down[2]
            hit = p + max(t, 0.0) * down
            z = self.surface_z(float(hit[0]), float(hit[1]))
        return max((z - float(p[2])) / down[2], 0.0)

    def read(self, state: VehicleState) -> RangeReading:
        """A noisy reading now."""
        c = self.config
        d = self.true_distance_m(state)
        if math.isfinite(d) and c.noise_m > 0:
            d += c.noise_m * float(self._rng.standard_normal())
        valid = math.isfinite(d) and c.min_m <= d <= c.max_m
        if not valid:
            d = c.max_m + 0.01 if not math.isfinite(d) or d > c.max_m else max(c.min_m - 0.01, 0)
        return RangeReading(d, valid, c.min_m, c.max_m, c.noise_m)
