"""The pad track: the Kalman filter of :mod:`kalman` driven by stamped observations.

Pure: ``PadTrack.step(stamp_s, z)`` takes numbers and returns numbers; no bus, no settings.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas.angles import fold_angle
from services.tracker import kalman
from services.tracker.kalman import DIM_X, DIM_Z, THETA_INDEX

# Status strings; equal to schemas.messages.TrackStatus values (checked by a test).
TRACKING = "tracking"
COASTING = "coasting"
LOST = "lost"


def _diag(values: tuple[float, ...]) -> np.ndarray:
    m = np.diag(np.asarray(values, dtype=np.float64))
    m.setflags(write=False)
    return m


@dataclass(frozen=True)
class TrackParams:
    """Parameters of :class:`PadTrack`; the defaults are the original implementation's.

    Attributes:
        Q: process noise covariance per step, shape (10, 10) [px^2, rad^2 and rates].
        R: observation noise covariance, shape (5, 5) [px^2, px^2, px^2, px^2, rad^2].
        P0: covariance at (re-)initialisation, shape (10, 10).
        tracking_max_age_s: "tracking" while the last valid observation is at most this old [s].
        lost_after_s: "coasting" up to this age, "lost" beyond it [s].
        gate_mahalanobis: reject an observation whose innovation's Mahalanobis distance
            sqrt(y' S^-1 y) exceeds this; None disables gating.
    """

    Q: np.ndarray = field(default_factory=lambda: _diag((1e-4,) * DIM_X))  # noqa: N815
    R: np.ndarray = field(  # noqa: N815
        default_factory=lambda: _diag((1e-4, 1e-4, 1e-2, 1e-2, 1e-2))
    )
    P0: np.ndarray = field(  # noqa: N815
        default_factory=lambda: _diag((2.0, 2.0, 5.0, 5.0, 5.625) + (1e-3,) * DIM_Z)
    )
    tracking_max_age_s: float = 0.25
    lost_after_s: float = 1.0
    gate_mahalanobis: float | None = None

    def __post_init__(self) -> None:
        for name, shape in (("Q", (DIM_X, DIM_X)), ("R", (DIM_Z, DIM_Z)), ("P0", (DIM_X, DIM_X))):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
            object.__setattr__(self, name, value)
        if not 0.0 <= self.tracking_max_age_s <= self.lost_after_s:
            raise ValueError(
                f"need 0 <= tracking_max_age_s <= lost_after_s, got "
                f"{self.tracking_max_age_s!r} and {self.lost_after_s!r}"
            )
        if self.gate_mahalanobis is not None and self.gate_mahalanobis <= 0.0:
            raise ValueError(f"gate_mahalanobis must be > 0 or None, got {self.gate_mahalanobis!r}")


@dataclass(frozen=True)
class TrackEstimate:
    """The track after one step.

    Attributes:
        x: state [x_c, y_c, O_w, O_h, theta, rates], shape (10,) [px, rad, px/s, rad/s];
            theta folded into [-pi/4, pi/4).
        P: covariance, shape (10, 10).
        status: "tracking", "coasting" or "lost".
        last_valid_age_s: stamp minus the stamp of the last accepted observation [s]; None if
            there never was one.
        updated: this step's observation corrected the state.
        ignored: this step was ignored (stamp not after the previous one).
        mahalanobis: the observation's Mahalanobis distance, None if there was no correction.
    """

    x: np.ndarray
    P: np.ndarray  # noqa: N815
    status: str
    last_valid_age_s: float | None
    updated: bool = False
    ignored: bool = False
    mahalanobis: float | None = None


class PadTrack:
    """Tracks the pad from stamped observations (the paper's Algorithm 1, tracking part).

    * dt is the difference of consecutive stamps (never a fixed period).
    * The first valid z initialises x = [z, 0, 0, 0, 0, 0], P = P0; so does the first valid z
      after the track became lost.
    * Every later step predicts (eqs. 6-7); a step with a z also corrects (eqs. 8-12), with the
      theta innovation wrapped for the pad's pi/2 symmetry; theta (x[4]) is folded into
      [-pi/4, pi/4) after each step.
    * A stamp not after the previous step's (duplicate or out of order) is ignored: nothing is
      predicted or corrected and the previous estimate is returned with ``ignored`` True. (An
      old observation cannot be applied to a newer state without retrodiction, and a duplicate
      would count the same measurement twice.)
    * Status is from the age of the last accepted observation: <= tracking_max_age_s
      "tracking", <= lost_after_s "coasting", else "lost" ("lost" before the first one). Once
      lost the estimate is frozen (no more prediction: it is not to be acted on and would drift
      without bound) until the next valid z re-initialises it.
    * With ``gate_mahalanobis`` set, an observation beyond the gate is not applied (the step
      coasts); if the gate keeps rejecting, the track ages to lost and re-initialises.

    Args:
        params: the parameters.
    """

    def __init__(self, params: TrackParams | None = None) -> None:
        self.params = params or TrackParams()
        self._x = np.zeros(DIM_X)
        self._P = self.params.P0.copy()  # noqa: N815
        self._active = False  # initialised and not lost
        self._last_stamp_s: float | None = None
        self._last_valid_stamp_s: float | None = None
        self._last = TrackEstimate(self._x.copy(), self._P.copy(), LOST, None)

    @property
    def estimate(self) -> TrackEstimate:
        """The estimate after the last step ("lost" before any)."""
        return self._last

    def step(self, stamp_s: float, z: np.ndarray | None) -> TrackEstimate:
        """Advance the track to ``stamp_s`` and correct it with ``z`` if given.

        Args:
            stamp_s: capture stamp of the observation's frame [s].
            z: observation [x_c, y_c, O_w, O_h, theta] shape (5,) [px, rad], or None when the
                detector found nothing in this frame.

        Returns:
            The estimate at ``stamp_s`` (see the class docstring for the semantics).

        Raises:
            ValueError: if ``z`` is not shape (5,) or not finite, or ``stamp_s`` is not finite.
        """
        if not np.isfinite(stamp_s):
            raise ValueError(f"stamp_s must be finite, got {stamp_s!r}")
        if z is not None:
            z = np.asarray(z, dtype=np.float64)
            if z.shape != (DIM_Z,) or not np.all(np.isfinite(z)):
                raise ValueError(f"z must be 5 finite numbers, got {z!r}")
        if self._last_stamp_s is not None and stamp_s <= self._last_stamp_s:
            self._last = TrackEstimate(
                self._last.x, self._last.P, self._last.status, self._last.last_valid_age_s,
                ignored=True,
            )
            return self._last
        dt_s = None if self._last_stamp_s is None else stamp_s - self._last_stamp_s
        self._last_stamp_s = stamp_s
        updated = False
        mahalanobis = None
        if not self._active:
            if z is not None:
                self._x = np.concatenate([z, np.zeros(DIM_Z)])
                self._x[THETA_INDEX] = fold_angle(self._x[THETA_INDEX])
                self._P = self.params.P0.copy()
                self._active = True
                self._last_valid_stamp_s = stamp_s
                updated = True
        else:
            assert dt_s is not None
            p = self.params
            self._x, self._P = kalman.predict(self._x, self._P, kalman.transition(dt_s), p.Q)
            if z is not None:
                r = kalman.update(self._x, self._P, z, kalman.H, p.R, kalman.wrap_theta_residual)
                mahalanobis = r.mahalanobis
                if p.gate_mahalanobis is None or r.mahalanobis <= p.gate_mahalanobis:
                    self._x, self._P = r.x, r.P
                    self._last_valid_stamp_s = stamp_s
                    updated = True
            self._x[THETA_INDEX] = fold_angle(self._x[THETA_INDEX])
        age_s = None if self._last_valid_stamp_s is None else stamp_s - self._last_valid_stamp_s
        status = self._status(age_s)
        if status == LOST:
            self._active = False
        self._last = TrackEstimate(
            self._x.copy(), self._P.copy(), status, age_s, updated=updated,
            mahalanobis=mahalanobis,
        )
        return self._last

    def _status(self, age_s: float | None) -> str:
        """Status for the age of the last accepted observation."""
        if age_s is None or age_s > self.params.lost_after_s:
            return LOST
        if age_s <= self.params.tracking_max_age_s:
            return TRACKING
        return COASTING
