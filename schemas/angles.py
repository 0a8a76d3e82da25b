"""The square pad's orientation convention, shared by every producer and reader of theta.

``Observation.theta_rad``, ``TrackState.x[4]`` and ``GroundTruth.pad_theta_rad`` are angles
folded for the pad's four-fold symmetry into [-pi/4, pi/4).
"""

from __future__ import annotations

import math

import numpy as np

QUARTER_TURN_RAD = math.pi / 2  # [rad] period of a square's orientation
HALF_QUARTER_RAD = math.pi / 4  # [rad] folded angles live in [-pi/4, pi/4)


def fold_angle(a_rad: float | np.ndarray) -> float | np.ndarray:
    """Fold an angle for the square pad's four-fold symmetry into [-pi/4, pi/4).

    Args:
        a_rad: angle(s) [rad].

    Returns:
        The angle modulo pi/2, in [-pi/4, pi/4) [rad]; a float for a scalar, else an array of
        the same shape. Angles already in range are returned exactly, without rounding.
    """
    if np.ndim(a_rad) == 0:
        a = float(a_rad)
        if -HALF_QUARTER_RAD <= a < HALF_QUARTER_RAD:
            return a
        folded = (a + HALF_QUARTER_RAD) % QUARTER_TURN_RAD - HALF_QUARTER_RAD
        # The modulo may round to exactly the period; keep the half-open interval.
        return folded - QUARTER_TURN_RAD if folded >= HALF_QUARTER_RAD else folded
    a = np.asarray(a_rad, dtype=np.float64)
    folded = np.mod(a + HALF_QUARTER_RAD, QUARTER_TURN_RAD) - HALF_QUARTER_RAD
    folded = np.where(folded >= HALF_QUARTER_RAD, folded - QUARTER_TURN_RAD, folded)
    return np.where((a >= -HALF_QUARTER_RAD) & (a < HALF_QUARTER_RAD), a, folded)
