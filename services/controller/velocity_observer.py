"""The autopilot's horizontal velocity error over the pad, seen in the image (pure core).

An autopilot flies its *estimated* velocity to the setpoint. When the estimate is off (PX4
SIH's EKF here: 0.12-0.30 m/s per axis, correlated over seconds, docs/px4.md), the vehicle truly
flies the setpoint minus that error, and a visual loop of ~1/s metric gain leaves ~0.2 m of it
on the pad. The image measures the true velocity relative to the pad: the pad's offset from the
vehicle (de-rotated image error times height over focal length, turned to north/east by the
yaw) changes at minus that velocity. The difference between the autopilot's estimated velocity
and this one, low-passed, is the correction: sending setpoint + correction makes the vehicle
truly fly the setpoint over the pad. It also carries a moving pad's velocity (feed-forward) and
the part of the wind the autopilot's velocity loop leaves.

    v_rel = -(offset_k - offset_{k-1}) / dt       (vehicle over the pad, true)
    c    += min(dt / tau, 1) * (v_est - v_rel - c),  |c| <= max_mps per axis
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class VelocityObserver:
    """The correction [m/s] north/east to add to a velocity setpoint.

    Args:
        tau_s: low-pass time constant [s]; the per-frame visual velocity is noisy (at 4 m one
            pixel is 2 cm, over a 50 ms frame 0.4 m/s), 1 s leaves ~0.06 m/s of it there and
            less below.
        max_mps: bound on each component [m/s].
        max_gap_s: two tracked frames further apart than this are not differenced [s].
    """

    tau_s: float = 1.0
    max_mps: float = 0.5
    max_gap_s: float = 0.25
    north_mps: float = 0.0
    east_mps: float = 0.0
    rel_north_mps: float | None = None  # v_rel low-passed the same way; None until measured
    rel_east_mps: float | None = None
    _last: tuple[int, float, float] | None = None

    def update(self, stamp_ns: int, offset_ne_m: tuple[float, float],
               velocity_ne_mps: tuple[float, float]) -> None:
        """One tracked frame.

        Args:
            stamp_ns: the frame's stamp.
            offset_ne_m: the pad's (north, east) offset from the vehicle then [m].
            velocity_ne_mps: the autopilot's estimated velocity (north, east) [m/s].
        """
        last, self._last = self._last, (stamp_ns, offset_ne_m[0], offset_ne_m[1])
        if last is None or not all(map(math.isfinite, (*offset_ne_m, *velocity_ne_mps))):
            return
        dt_s = (stamp_ns - last[0]) / 1e9
        if not 0.0 < dt_s <= self.max_gap_s:
            return
        gain = min(dt_s / self.tau_s, 1.0)
        rel_n = -(offset_ne_m[0] - last[1]) / dt_s
        rel_e = -(offset_ne_m[1] - last[2]) / dt_s
        self.north_mps = _clamp(self.north_mps + gain * (velocity_ne_mps[0] - rel_n
                                                         - self.north_mps), self.max_mps)
        self.east_mps = _clamp(self.east_mps + gain * (velocity_ne_mps[1] - rel_e
                                                       - self.east_mps), self.max_mps)
        if self.rel_north_mps is None or self.rel_east_mps is None:
            self.rel_north_mps, self.rel_east_mps = rel_n, rel_e
        else:
            self.rel_north_mps += gain * (rel_n - self.rel_north_mps)
            self.rel_east_mps += gain * (rel_e - self.rel_east_mps)

    def relative_speed_mps(self) -> float | None:
        """The low-passed speed of the vehicle over the pad [m/s], None if not measured."""
        if self.rel_north_mps is None or self.rel_east_mps is None:
            return None
        return math.hypot(self.rel_north_mps, self.rel_east_mps)

    def gap(self) -> None:
        """A frame without a tracked pad: the next one is not differenced with the last."""
        self._last = None
        self.rel_north_mps = self.rel_east_mps = None

    def reset(self) -> None:
        """Forget everything (a new landing)."""
        self.north_mps = self.east_mps = 0.0
        self._last = None
        self.rel_north_mps = self.rel_east_mps = None

    def body_mps(self, yaw_rad: float) -> tuple[float, float]:
        """The correction in the body frame (forward, right) at ``yaw_rad``."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        return c * self.north_mps + s * self.east_mps, -s * self.north_mps + c * self.east_mps


def _clamp(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)
