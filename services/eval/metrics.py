"""What a landing achieved, per trial and over many: the paper's two tables and more. Pure.

Truth comes from the world (the sim's :class:`schemas.GroundTruth`, i.e. the projection of the
pad's known geometry through the known camera pose), never from the blocks being measured:

* image errors during the landing (the paper's first table): eq. 13's errors of the *true* pad
  centroid and orientation in the image, ``e_x = c_x - x_c``, ``e_y = c_y - y_c`` [px],
  ``e_theta = -theta`` [deg], over the frames flown in OFFBOARD up to the land request, with the
  pad in the image. (The controller's own errors, computed on the tracker's estimate, are kept
  per trial as ``controller_error_rmse``.)
* touchdown error (the paper's second table): the vehicle's position minus the pad's at the first
  ground contact after flight, north (x) and east (y) [m], its horizontal norm, and the heading
  error modulo the pad's 90 degree symmetry [deg].
* success: landed (touched down and disarmed after the autopilot's land) on the pad, i.e. the
  vehicle's centre within half the pad's side of the pad's centre, in both pad axes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas import FlightMode, GroundTruth, SetpointMode
from services.launcher.summary import approach_start_ns, find_touchdown

NS_PER_S = 1e9
TRACKING = "tracking"
FALLBACK_PHASE = "fallback"  # the controller's final action after its last retry
LANDED_PHASE = "landed"  # the controller's landing condition, latched


@dataclass(frozen=True)
class StepRecord:
    """What one frame did, for metrics and plots (NaN where a value did not exist).

    Attributes:
        t_s: frame stamp (sim time) [s].
        truth: the world at that frame.
        obs_z: the detector's Z = [x_c, y_c, O_w, O_h, theta] [px, rad], NaN if not valid.
        track_x: the tracker's X[0:5] [px, rad]; ``track_status`` its status ("" if none).
        mode: the setpoint's mode value ("" if no setpoint); ``vx/vy/vz/yaw_rate`` its body
            velocities [m/s] and yaw rate [rad/s]; ``controller_state`` the state machine's.
        e_ctl: the controller's eq. 13 errors (e_x, e_y [px], e_theta [rad]) or NaN.
        phase: the gateway's mission phase value.
        cx_px, cy_px: the principal point of the frame [px].
    """

    t_s: float
    truth: GroundTruth
    obs_z: tuple[float, float, float, float, float]
    track_x: tuple[float, float, float, float, float]
    track_status: str
    mode: str
    vx: float
    vy: float
    vz: float
    yaw_rate: float
    controller_state: str
    e_ctl: tuple[float, float, float]
    phase: str
    cx_px: float
    cy_px: float


def descending(mode: str, vz_mps: float, previous_mode: str) -> bool:
    """Whether a setpoint commands a descent: a down velocity, eq. 15's DESCEND, or a new LAND.

    A LAND setpoint hands over to the autopilot's land, which descends; only the first of a run
    of LAND setpoints makes that decision (the controller latches it).
    """
    if mode == SetpointMode.LAND.value:
        return previous_mode != SetpointMode.LAND.value
    return mode == SetpointMode.DESCEND.value or vz_mps > 0.0


def descents_while_not_tracking(statuses: Sequence[str], modes: Sequence[str],
                                vz_mps: Sequence[float], phases: Sequence[str] | None = None
                                ) -> int:
    """How many setpoints commanded a descent while their track state was not ``tracking``.

    A descent is what :func:`descending` says; the status is that of the state the setpoint
    was derived from. Setpoints of the controller's ``fallback`` phase (the configured final
    action after the last retry, e.g. land in place) are a deliberate blind descent and are
    counted apart (``fallbacks`` of a trial), not here. In the ``landed`` phase only its first
    setpoint is the decision (taken on a tracking state and latched): the descent that follows,
    the autopilot's land or the touchdown flown in OFFBOARD, is not counted again.

    Args:
        statuses: the track status of each setpoint's state, in order.
        modes: each setpoint's mode value.
        vz_mps: each setpoint's body down velocity [m/s].
        phases: each setpoint's controller phase (None: no phase known, nothing excluded).
    """
    count, previous, previous_phase = 0, "", ""
    phases = phases if phases is not None else [""] * len(modes)
    for status, mode, vz, phase in zip(statuses, modes, vz_mps, phases, strict=True):
        latched = phase == LANDED_PHASE and previous_phase == LANDED_PHASE
        if (mode and descending(mode, vz, previous) and status != TRACKING
                and phase != FALLBACK_PHASE and not latched):
            count += 1
        previous, previous_phase = mode, phase
    return count


def _rmse(values: np.ndarray) -> float | None:
    return None if values.size == 0 else float(np.sqrt(np.mean(values ** 2)))


def _std(values: np.ndarray) -> float | None:
    return None if values.size == 0 else float(np.std(values))


def landing_window(records: Sequence[StepRecord]) -> list[StepRecord]:
    """The frames of the visual landing: flown in OFFBOARD, up to and including the land request."""
    out: list[StepRecord] = []
    for r in records:
        if r.truth.flight_mode is FlightMode.OFFBOARD:
            out.append(r)
            if r.mode == SetpointMode.LAND.value:
                break
        elif out:
            break
    return out


def true_image_errors(records: Sequence[StepRecord]) -> np.ndarray:
    """Eq. 13's errors of the true pad, shape (n, 3): e_x, e_y [px], e_theta [deg].

    Only frames in which the pad's centre projects into the image (truth has a centroid).
    """
    rows = [(r.cx_px - r.truth.pad_centroid_px[0], r.cy_px - r.truth.pad_centroid_px[1],
             -math.degrees(r.truth.pad_theta_rad))
            for r in records
            if r.truth.pad_centroid_px is not None and r.truth.pad_theta_rad is not None]
    return np.array(rows, dtype=float).reshape(-1, 3)


@dataclass
class TrialOutcome:
    """One trial's numbers (``per_trial`` of landing.json)."""

    seed: int
    landed: bool
    success: bool
    outcome: str
    touchdown_error_m: float | None
    touchdown_error_ned_m: tuple[float, float] | None
    heading_error_deg: float | None
    time_to_land_s: float | None
    retries: int
    fallback: bool
    descents_while_not_tracking: int
    image_error_rmse: dict[str, float | None]
    image_error_std: dict[str, float | None]
    controller_error_rmse: dict[str, float | None]
    image_error_sums: dict[str, object]
    sim_time_s: float
    wall_time_s: float
    cpu_time_s: float
    frames: int

    def to_dict(self) -> dict[str, object]:
        """Plain data for JSON."""
        return dict(self.__dict__)


def trial_outcome(seed: int, records: Sequence[StepRecord], *, landed_phase: bool, retries: int,
                  outcome: str, wall_time_s: float, cpu_time_s: float) -> TrialOutcome:
    """The numbers of one trial from its step records."""
    truths = [r.truth for r in records]
    touchdown = find_touchdown(truths)
    start_ns = approach_start_ns(truths)
    err_ned = success = None
    if touchdown is not None:
        gt = next(t for t in truths if t.header.stamp_ns == touchdown.stamp_ns)
        dn = gt.vehicle_position_ned_m[0] - gt.pad_position_ned_m[0]
        de = gt.vehicle_position_ned_m[1] - gt.pad_position_ned_m[1]
        err_ned = (dn, de)
        c, s = math.cos(gt.pad_yaw_rad), math.sin(gt.pad_yaw_rad)
        along, across = c * dn + s * de, -s * dn + c * de  # in the pad's own axes
        success = max(abs(along), abs(across)) <= gt.pad_size_m / 2
    landed = touchdown is not None and landed_phase
    window = landing_window(records)
    e_true = true_image_errors(window)
    e_ctl = np.array([r.e_ctl for r in window if math.isfinite(r.e_ctl[0])],
                     dtype=float).reshape(-1, 3)
    setpoints = [r for r in records if r.mode]
    return TrialOutcome(
        seed=seed, landed=landed, success=bool(landed and success), outcome=outcome,
        touchdown_error_m=None if touchdown is None else touchdown.position_error_m,
        touchdown_error_ned_m=err_ned,
        heading_error_deg=None if touchdown is None else touchdown.heading_error_deg,
        time_to_land_s=(None if touchdown is None or start_ns is None
                        else (touchdown.stamp_ns - start_ns) / NS_PER_S),
        retries=retries,
        fallback=any(r.controller_state == FALLBACK_PHASE for r in records),
        descents_while_not_tracking=descents_while_not_tracking(
            [r.track_status for r in setpoints], [r.mode for r in setpoints],
            [r.vz for r in setpoints], [r.controller_state for r in setpoints]),
        image_error_rmse={"x_px": _rmse(e_true[:, 0]), "y_px": _rmse(e_true[:, 1]),
                          "theta_deg": _rmse(e_true[:, 2])},
        image_error_std={"x_px": _std(e_true[:, 0]), "y_px": _std(e_true[:, 1]),
                         "theta_deg": _std(e_true[:, 2])},
        controller_error_rmse={"x_px": _rmse(e_ctl[:, 0]), "y_px": _rmse(e_ctl[:, 1]),
                               "theta_deg": _rmse(np.degrees(e_ctl[:, 2]))},
        image_error_sums={"n": int(e_true.shape[0]), "sum": e_true.sum(axis=0).tolist(),
                          "sum_sq": (e_true ** 2).sum(axis=0).tolist()},
        sim_time_s=records[-1].t_s if records else 0.0, wall_time_s=wall_time_s,
        cpu_time_s=cpu_time_s, frames=len(records))


def _stats(values: Sequence[float], *which: str) -> dict[str, float | None]:
    a = np.asarray([v for v in values if v is not None], dtype=float)
    funcs = {"mean": np.mean, "std": np.std, "max": np.max,
             "p95": lambda x: np.percentile(x, 95)}
    return {k: (None if a.size == 0 else float(funcs[k](a))) for k in which}


def pooled_image_errors(outcomes: Sequence[TrialOutcome]) -> tuple[dict, dict]:
    """RMSE and std of the true image errors over every landing frame of every trial.

    Returns:
        ({"x_px", "y_px", "theta_deg"} RMSE, the same keys' std); None values without frames.
    """
    n = sum(int(o.image_error_sums["n"]) for o in outcomes)  # type: ignore[call-overload]
    keys = ("x_px", "y_px", "theta_deg")
    if n == 0:
        return dict.fromkeys(keys), dict.fromkeys(keys)
    total = np.sum([o.image_error_sums["sum"] for o in outcomes], axis=0) / n
    total_sq = np.sum([o.image_error_sums["sum_sq"] for o in outcomes], axis=0) / n
    rmse = np.sqrt(total_sq)
    std = np.sqrt(np.maximum(total_sq - total ** 2, 0.0))
    return ({k: float(v) for k, v in zip(keys, rmse, strict=True)},
            {k: float(v) for k, v in zip(keys, std, strict=True)})


def aggregate(outcomes: Sequence[TrialOutcome], **meta: object) -> dict[str, object]:
    """landing.json: the batch's statistics, ``meta`` (scenario, controller, ...) and per trial.

    The first table (image errors) pools every landing frame of every trial; the second
    (touchdown) takes one sample per trial that touched down.
    """
    rmse, std = pooled_image_errors(outcomes)
    n = len(outcomes)
    landed = [o for o in outcomes if o.touchdown_error_m is not None]
    wall = sum(o.wall_time_s for o in outcomes)
    cpu = sum(o.cpu_time_s for o in outcomes)
    sim = sum(o.sim_time_s for o in outcomes)
    return {
        **meta,
        "success_rate": (sum(o.success for o in outcomes) / n) if n else None,
        "landed_rate": (sum(o.landed for o in outcomes) / n) if n else None,
        "touchdown_error_m": _stats([o.touchdown_error_m for o in landed],
                                    "mean", "std", "p95", "max"),
        "touchdown_error_x_m": _stats([o.touchdown_error_ned_m[0] for o in landed], "mean", "std"),
        "touchdown_error_y_m": _stats([o.touchdown_error_ned_m[1] for o in landed], "mean", "std"),
        "heading_error_deg": _stats([o.heading_error_deg for o in landed], "mean", "std"),
        "image_error_rmse": rmse,
        "image_error_std": std,
        "time_to_land_s": _stats([o.time_to_land_s for o in landed], "mean", "p95"),
        "retries": {"mean": float(np.mean([o.retries for o in outcomes])) if n else None,
                    "max": max((o.retries for o in outcomes), default=None)},
        "descents_while_not_tracking": int(sum(o.descents_while_not_tracking for o in outcomes)),
        "fallback_rate": (sum(o.fallback for o in outcomes) / n) if n else None,
        "speed_x_realtime": (sim / wall) if wall > 0 else None,
        "speed_x_realtime_cpu": (sim / cpu) if cpu > 0 else None,
        "per_trial": [o.to_dict() for o in outcomes],
    }

