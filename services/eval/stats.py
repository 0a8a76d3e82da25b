"""Error statistics shared by the evaluations. Pure numpy."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from schemas.angles import fold_angle

# The observation's entries in Z order [x_c, y_c, O_w, O_h, theta], with the report's names.
STATE_NAMES = ("centroid_x_px", "centroid_y_px", "width_px", "height_px", "angle_deg")
MAD_TO_STD = 1.4826  # std of a normal distribution / its median absolute deviation


def observation_error(z: np.ndarray, truth_z: np.ndarray) -> np.ndarray:
    """The error Z - truth, shape (5,) [px x4, deg]; theta folded for the square's symmetry."""
    e = np.asarray(z, dtype=np.float64)[:5] - truth_z
    e[4] = math.degrees(fold_angle(float(e[4])))
    return e


def error_stats(errors: Sequence[np.ndarray] | np.ndarray) -> dict[str, dict[str, float | int]]:
    """Per state: mean and std of the absolute error, bias (signed mean), rms, robust std, n.

    Args:
        errors: signed errors, shape (N, 5) [px x4, deg].

    Returns:
        ``{state: {"mean", "std", "bias", "rms", "robust_std", "n"}}``; values None when N = 0.
        ``robust_std`` is 1.4826 x the median absolute deviation of the signed error (the
        noise level without the influence of a few gross errors).
    """
    e = np.asarray(errors, dtype=np.float64).reshape(-1, 5)
    out: dict[str, dict[str, float | int]] = {}
    for i, name in enumerate(STATE_NAMES):
        col = e[:, i]
        if col.size == 0:
            out[name] = {"mean": None, "std": None, "bias": None, "rms": None,
                         "robust_std": None, "n": 0}
            continue
        a = np.abs(col)
        out[name] = {"mean": round(float(a.mean()), 4), "std": round(float(a.std()), 4),
                     "bias": round(float(col.mean()), 4),
                     "rms": round(float(np.sqrt(np.mean(col**2))), 4),
                     "robust_std": round(MAD_TO_STD * float(np.median(np.abs(
                         col - np.median(col)))), 4),
                     "n": int(col.size)}
    return out


def percentiles_ms(samples_s: Sequence[float]) -> dict[str, float | None]:
    """p50 and p95 of durations given in seconds, in milliseconds."""
    if len(samples_s) == 0:
        return {"p50": None, "p95": None}
    ms = 1e3 * np.asarray(samples_s, dtype=np.float64)
    return {"p50": round(float(np.percentile(ms, 50)), 3),
            "p95": round(float(np.percentile(ms, 95)), 3)}


def rate(hits: int, total: int) -> float | None:
    """The fraction hits / total, rounded;, None when total is 0."""
    return None if total == 0 else round(hits / total, 4)
