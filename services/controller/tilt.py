"""Tilt compensation: the image measurement as a level camera would have seen it.

Pure: numbers in, numbers out; no bus, no settings, no clock.

A camera rigidly mounted on the body tilts with it, so a roll or pitch of a few degrees moves a
pad that is straight below by tens of pixels (at fx = 205 px, 5 deg is 18 px). Eq. 13's errors
must be taken in a *level* camera (same yaw and position, optical axis straight down), or the
vehicle chases its own attitude. The correction is a pure rotation of the viewing ray:

- camera ray of pixel (u, v): ``r_c = [(u - cx)/fx, (v - cy)/fy, 1]`` (intrinsics of the frame);
- camera -> body FRD: ``r_b = M r_c``, ``M = [a_x | a_y | down]``, the columns being the body
  directions of image +x, image +y and the optical axis (the mounting; optical axis = body down);
- body -> level (yaw removed, ZYX Euler ``R = Rz(yaw) Ry(pitch) Rx(roll)``):
  ``r_l = Ry(pitch) Rx(roll) r_b``;
- level body -> level camera: ``r_c' = M^T r_l``; the level pixel is
  ``(cx + fx r_c'x / r_c'z, cy + fy r_c'y / r_c'z)``.

The pad's orientation theta is de-rotated the same way, by de-rotating a second point one
``SPAN_PX`` along theta from the centroid and taking the angle between the two level points.

:class:`AttitudeHistory` keeps the last second or so of (stamp, roll, pitch) from telemetry and
interpolates the attitude at a frame's capture stamp, since the track state arrives tens of
milliseconds after the frame it describes.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque
from dataclasses import dataclass

from schemas.angles import fold_angle

NS_PER_S = 1e9
SPAN_PX = 20.0  # [px] distance of the second point used to de-rotate theta
MIN_RAY_Z = 1e-3  # a ray at or above the level horizon has no level pixel


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics [px]: focal lengths and principal point."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float


def mounting_matrix(a_x: tuple[float, float], a_y: tuple[float, float]
                    ) -> tuple[tuple[float, float, float], ...]:
    """M (3x3, row-major): body FRD = M @ camera (x right, y down, z optical axis).

    Args:
        a_x: body (forward, right) unit vector of image +x.
        a_y: body (forward, right) unit vector of image +y; the optical axis is body down.
    """
    return ((a_x[0], a_y[0], 0.0), (a_x[1], a_y[1], 0.0), (0.0, 0.0, 1.0))


def _mul(m: tuple[tuple[float, float, float], ...], v: tuple[float, float, float]
         ) -> tuple[float, float, float]:
    return (m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
            m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2])


def _mul_t(m: tuple[tuple[float, float, float], ...], v: tuple[float, float, float]
           ) -> tuple[float, float, float]:
    return (m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
            m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
            m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2])


def body_to_level(v: tuple[float, float, float], roll_rad: float, pitch_rad: float
                  ) -> tuple[float, float, float]:
    """``Ry(pitch) Rx(roll) v``: a body FRD vector in the yaw-only (level) frame."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    x, y, z = v
    y, z = cr * y - sr * z, sr * y + cr * z  # Rx(roll)
    x, z = cp * x + sp * z, -sp * x + cp * z  # Ry(pitch)
    return (x, y, z)


def level_pixel(u_px: float, v_px: float, roll_rad: float, pitch_rad: float, k: Intrinsics,
                m: tuple[tuple[float, float, float], ...]) -> tuple[float, float] | None:
    """Where a level camera at the same place would see the point seen at (u, v).

    Returns:
        (u', v') [px], or None if the point lies at or above the level horizon.
    """
    r_c = ((u_px - k.cx_px) / k.fx_px, (v_px - k.cy_px) / k.fy_px, 1.0)
    r_l = _mul_t(m, body_to_level(_mul(m, r_c), roll_rad, pitch_rad))
    if r_l[2] < MIN_RAY_Z:
        return None
    return (k.cx_px + k.fx_px * r_l[0] / r_l[2], k.cy_px + k.fy_px * r_l[1] / r_l[2])


def level_measurement(x_c_px: float, y_c_px: float, theta_rad: float, roll_rad: float,
                      pitch_rad: float, k: Intrinsics, m: tuple[tuple[float, float, float], ...]
                      ) -> tuple[float, float, float] | None:
    """The pad's centroid and folded orientation as a level camera would measure them.

    Returns:
        (x_c', y_c', theta') [px, px, rad], or None if the centroid is above the level horizon.
    """
    centre = level_pixel(x_c_px, y_c_px, roll_rad, pitch_rad, k, m)
    ahead = level_pixel(x_c_px + SPAN_PX * math.cos(theta_rad),
                        y_c_px + SPAN_PX * math.sin(theta_rad), roll_rad, pitch_rad, k, m)
    if centre is None or ahead is None:
        return None
    theta = float(fold_angle(math.atan2(ahead[1] - centre[1], ahead[0] - centre[0])))
    return (centre[0], centre[1], theta)


class AttitudeHistory:
    """The last ``span_s`` of (stamp, roll, pitch), interpolated at a stamp.

    Args:
        span_s: how much history to keep [s] (> the pipeline latency).
    """

    def __init__(self, span_s: float = 1.0) -> None:
        self.span_ns = int(span_s * NS_PER_S)
        self._stamps: deque[int] = deque()
        self._attitudes: deque[tuple[float, float]] = deque()

    def add(self, stamp_ns: int, roll_rad: float, pitch_rad: float) -> None:
        """Record one attitude.

        Out-of-order or duplicate stamps and non-finite angles are ignored.
        """
        if not (math.isfinite(roll_rad) and math.isfinite(pitch_rad)):
            return
        if self._stamps and stamp_ns <= self._stamps[-1]:
            return
        self._stamps.append(stamp_ns)
        self._attitudes.append((roll_rad, pitch_rad))
        while self._stamps and self._stamps[0] < stamp_ns - self.span_ns:
            self._stamps.popleft()
            self._attitudes.popleft()

    def clear(self) -> None:
        """Forget everything."""
        self._stamps.clear()
        self._attitudes.clear()

    def at(self, stamp_ns: int) -> tuple[float, float] | None:
        """(roll, pitch) [rad] at ``stamp_ns``.

        Linear between the two samples around it, the nearest end sample outside the kept
        span, None if empty.
        """
        if not self._stamps:
            return None
        i = bisect_left(self._stamps, stamp_ns)
        if i == 0:
            return self._attitudes[0]
        if i == len(self._stamps):
            return self._attitudes[-1]
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        (r0, p0), (r1, p1) = self._attitudes[i - 1], self._attitudes[i]
        w = (stamp_ns - t0) / (t1 - t0)
        return (r0 + w * (r1 - r0), p0 + w * (p1 - p0))
