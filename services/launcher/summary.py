"""What a simulated landing achieved, computed from the messages it left on the bus. Pure."""

from __future__ import annotations

import math
import signal
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from schemas import FlightMode, GroundTruth, SetpointSent
from schemas.angles import fold_angle

AIRBORNE_HEIGHT_M = 0.3  # [m] above this the vehicle has left the ground
NS_PER_S = 1e9


@dataclass
class Touchdown:
    """The first ground contact after the vehicle had been airborne."""

    stamp_ns: int
    position_error_m: float
    heading_error_deg: float


def find_touchdown(truth: Sequence[GroundTruth]) -> Touchdown | None:
    """The first on-ground sample after an airborne one, with its errors (None if none)."""
    airborne = False
    for gt in truth:
        if gt.height_agl_m > AIRBORNE_HEIGHT_M and not gt.on_ground:
            airborne = True
        elif airborne and gt.on_ground:
            dn = gt.vehicle_position_ned_m[0] - gt.pad_position_ned_m[0]
            de = gt.vehicle_position_ned_m[1] - gt.pad_position_ned_m[1]
            heading = fold_angle(gt.pad_yaw_rad - gt.vehicle_yaw_rad)
            return Touchdown(gt.header.stamp_ns, math.hypot(dn, de), abs(math.degrees(heading)))
    return None


def approach_start_ns(truth: Sequence[GroundTruth]) -> int | None:
    """Sim time at which the visual approach began: the first frame flown in OFFBOARD."""
    for gt in truth:
        if gt.flight_mode is FlightMode.OFFBOARD:
            return gt.header.stamp_ns
    return None


def latency_ms(sent: Sequence[SetpointSent]) -> dict[str, float | int | None]:
    """p50/p99/max of frame publication -> MAVLink send, wall time [ms]."""
    samples = np.array([(s.send_wall_ns - s.header.source_wall_ns) / 1e6 for s in sent
                        if s.header.source_wall_ns > 0], dtype=float)
    if samples.size == 0:
        return {"p50": None, "p99": None, "max": None, "count": 0}
    return {"p50": round(float(np.percentile(samples, 50)), 3),
            "p99": round(float(np.percentile(samples, 99)), 3),
            "max": round(float(samples.max()), 3), "count": int(samples.size)}


def describe_exit(code: int | None) -> str:
    """A process's end in words: ``exited with code 1``, ``killed by SIGKILL``, ``still running``.

    Args:
        code: ``Popen.returncode`` (negative: the signal that ended it).
    """
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    if code > 128:  # a shell's (or our second-signal handler's) 128 + signal number
        try:
            return f"exited with code {code} ({signal.Signals(code - 128).name})"
        except ValueError:
            pass
    return f"exited with code {code}"


@dataclass
class Summary:
    """The JSON summary of ``padland up``.

    ``landed_on_pad`` is the verdict: touched down and disarmed with the vehicle's centre within
    ``pad_radius_m`` of the pad's centre (default half the pad's side); ``landed`` alone says
    only that it came down.
    """

    landed: bool
    landed_on_pad: bool
    pad_radius_m: float | None
    position_error_m: float | None
    heading_error_deg: float | None
    time_to_land_s: float | None
    touchdown_sim_time_s: float | None  # the touchdown's instant: in lockstep, set by the seed
    sim_time_s: float | None
    frames: int
    seed: int
    wall_time_s: float
    latency_ms: dict[str, float | int | None]
    outcome: str
    pad: str | None = None
    lockstep: bool = True
    scenario: str | None = None
    services: dict[str, dict[str, object]] = field(default_factory=dict)
    rejects: dict[str, int] = field(default_factory=dict)  # "<service> <key>:<reason>": count

    def to_dict(self) -> dict[str, object]:
        """Plain data for JSON."""
        return asdict(self)


def summarise(truth: Sequence[GroundTruth], sent: Sequence[SetpointSent], *, landed_phase: bool,
              seed: int, wall_time_s: float, outcome: str, pad_radius_m: float | None = None,
              **extra: object) -> Summary:
    """Build the summary.

    ``landed`` needs both the touchdown and the gateway's landed phase; ``landed_on_pad`` also a
    touchdown within ``pad_radius_m`` of the pad's centre (default: half the pad's side, from
    the ground truth).
    """
    touchdown = find_touchdown(truth)
    if pad_radius_m is None and truth:
        pad_radius_m = truth[-1].pad_size_m / 2.0
    landed = bool(touchdown is not None and landed_phase)
    on_pad = bool(landed and touchdown is not None and pad_radius_m is not None
                  and touchdown.position_error_m <= pad_radius_m)
    start_ns = approach_start_ns(truth)
    time_to_land = None
    if touchdown is not None and start_ns is not None:
        time_to_land = round((touchdown.stamp_ns - start_ns) / NS_PER_S, 3)
    return Summary(
        landed=landed, landed_on_pad=on_pad,
        pad_radius_m=None if pad_radius_m is None else round(pad_radius_m, 4),
        position_error_m=None if touchdown is None else round(touchdown.position_error_m, 4),
        heading_error_deg=None if touchdown is None else round(touchdown.heading_error_deg, 3),
        time_to_land_s=time_to_land,
        touchdown_sim_time_s=(None if touchdown is None
                              else round(touchdown.stamp_ns / NS_PER_S, 3)),
        sim_time_s=round(truth[-1].header.stamp_ns / NS_PER_S, 3) if truth else None,
        frames=len(truth), seed=seed, wall_time_s=round(wall_time_s, 3),
        latency_ms=latency_ms(sent), outcome=outcome, **extra)  # type: ignore[arg-type]
