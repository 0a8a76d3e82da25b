"""The paper's linear Kalman filter, eqs. (3)-(12), as pure functions.

State X = [x_c, y_c, O_w, O_h, theta, and their rates] (eq. 5), observation
Z = [x_c, y_c, O_w, O_h, theta]. Names follow filterpy: x, P, F (the paper's A), Q, H, R, z,
y (the paper's Y), S, K.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from schemas.angles import fold_angle

DIM_Z = 5  # observation size
DIM_X = 10  # state size
THETA_INDEX = 4  # index of theta in z and x

# Upper quantiles of the chi-square distribution with 5 degrees of freedom (DIM_Z): the squared
# Mahalanobis distance y' S^-1 y of a correctly modelled observation exceeds CHI2_5DOF[p] with
# probability 1 - p (standard tables, e.g. NIST/SEMATECH e-Handbook 1.3.6.7.4; checked against
# scipy.stats.chi2.ppf in the tests).
CHI2_5DOF = {0.95: 11.070, 0.99: 15.086, 0.995: 16.750, 0.999: 20.515}

# H = [I5 0]: the observation is the first half of the state (eq. obs).
H = np.hstack([np.eye(DIM_Z), np.zeros((DIM_Z, DIM_Z))])
H.setflags(write=False)

Residual = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class UpdateResult:
    """The result of one correction.

    Attributes:
        x: posterior state, shape (n,).
        P: posterior covariance, shape (n, n).
        y: innovation, shape (m,).
        S: innovation covariance, shape (m, m).
        K: Kalman gain, shape (n, m).
        mahalanobis: sqrt(y' S^-1 y), for gating (its square is chi-square distributed with m
            degrees of freedom when the model's noise is right).
    """

    x: np.ndarray
    P: np.ndarray  # noqa: N815 (filterpy / paper name)
    y: np.ndarray
    S: np.ndarray  # noqa: N815
    K: np.ndarray  # noqa: N815
    mahalanobis: float


def transition(dt_s: float) -> np.ndarray:
    """The constant-velocity transition matrix F (the paper's A, eqs. 3-4 and amat).

    Args:
        dt_s: time since the previous state [s].

    Returns:
        F = [[I5, dt I5], [0, I5]], shape (10, 10).
    """
    F = np.eye(DIM_X)  # noqa: N806
    F[:DIM_Z, DIM_Z:] = dt_s * np.eye(DIM_Z)
    return F


def white_noise_acceleration_q(dt_s: float, q_accel: np.ndarray) -> np.ndarray:
    """Process noise Q(dt) of the constant-velocity model driven by white-noise acceleration.

    Each observed quantity i (x_c, y_c, O_w, O_h, theta) and its rate form a [position, rate]
    pair whose acceleration is continuous white noise of spectral density q_i. Integrating it
    over dt (the exact discretisation, filterpy's ``Q_continuous_white_noise``) gives
    Q_pp = q dt^3 / 3, Q_pr = q dt^2 / 2, Q_rr = q dt. Because Q grows with dt, the filter's
    bandwidth in seconds is the same at any frame rate, and a long gap (coasting) widens P as
    the model says it should.

    Args:
        dt_s: time step [s], >= 0.
        q_accel: the five spectral densities, shape (5,) [px^2/s^3 x4, rad^2/s^3].

    Returns:
        Q, shape (10, 10), in the state's order [quantities, rates].
    """
    q = np.asarray(q_accel, dtype=np.float64)
    Q = np.zeros((DIM_X, DIM_X))  # noqa: N806
    idx = np.arange(DIM_Z)
    Q[idx, idx] = q * dt_s**3 / 3.0
    Q[idx, idx + DIM_Z] = Q[idx + DIM_Z, idx] = q * dt_s**2 / 2.0
    Q[idx + DIM_Z, idx + DIM_Z] = q * dt_s
    return Q


def wrap_theta_residual(z: np.ndarray, Hx: np.ndarray) -> np.ndarray:  # noqa: N803
    """Y = z - Hx with the theta entry wrapped to [-pi/4, pi/4) (period pi/2).

    The square pad looks the same every quarter turn, so theta = +44 deg and -44 deg are 2 deg
    apart, not 88; without this wrap a pad turning through 45 deg would drag the estimate back
    through 0.

    Args:
        z: observation, shape (5,).
        Hx: predicted observation, shape (5,).

    Returns:
        The innovation, shape (5,).
    """
    y = z - Hx
    y[THETA_INDEX] = fold_angle(y[THETA_INDEX])
    return y


def predict(
    x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray  # noqa: N803
) -> tuple[np.ndarray, np.ndarray]:
    """The prediction step, eqs. (6)-(7).

    Args:
        x: state, shape (n,).
        P: covariance, shape (n, n).
        F: transition matrix, shape (n, n).
        Q: process noise covariance, shape (n, n).

    Returns:
        (x_prior, P_prior).
    """
    # eq. 6: x = F x
    x_prior = F @ x
    # eq. 7: P = F P F' + Q
    P_prior = F @ P @ F.T + Q  # noqa: N806
    return x_prior, P_prior


def update(
    x: np.ndarray,
    P: np.ndarray,  # noqa: N803
    z: np.ndarray,
    H: np.ndarray,  # noqa: N803
    R: np.ndarray,  # noqa: N803
    residual: Residual | None = None,
) -> UpdateResult:
    """The correction step, eqs. (8)-(12), with the Joseph-form covariance update.

    Args:
        x: prior state, shape (n,).
        P: prior covariance, shape (n, n).
        z: observation, shape (m,).
        H: observation matrix, shape (m, n).
        R: observation noise covariance, shape (m, m).
        residual: ``residual(z, Hx) -> y``; None for plain subtraction. The tracker passes
            :func:`wrap_theta_residual` so the theta innovation respects the pi/2 period.

    Returns:
        The posterior and the intermediate quantities (see UpdateResult).

    Raises:
        numpy.linalg.LinAlgError: if S is singular.
    """
    Hx = H @ x  # noqa: N806
    # eq. 8: y = z - H x
    y = residual(z, Hx) if residual is not None else z - Hx
    PHt = P @ H.T  # noqa: N806
    # eq. 9: S = H P H' + R
    S = H @ PHt + R  # noqa: N806
    SI = np.linalg.inv(S)  # noqa: N806
    # eq. 10: K = P H' S^-1
    K = PHt @ SI  # noqa: N806
    # eq. 11: x = x + K y
    x_post = x + K @ y
    # eq. 12 in Joseph form: P = (I - KH) P (I - KH)' + K R K'. It equals (I - KH) P for the
    # optimal K but stays symmetric and positive semi-definite under rounding and for any K,
    # which the short form does not (it subtracts two nearly equal matrices).
    I_KH = np.eye(P.shape[0]) - K @ H  # noqa: N806
    P_post = I_KH @ P @ I_KH.T + K @ R @ K.T  # noqa: N806
    mahalanobis = float(np.sqrt(max(0.0, float(y @ SI @ y))))
    return UpdateResult(x=x_post, P=P_post, y=y, S=S, K=K, mahalanobis=mahalanobis)
