"""The pad track: the Kalman filter of :mod:`kalman` driven by stamped observations.

Pure: ``PadTrack.step(stamp_s, z)`` takes numbers and returns numbers; no bus, no settings.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas.angles import fold_angle
from services.tracker import kalman
from services.tracker.kalman import CHI2_5DOF, DIM_X, DIM_Z, THETA_INDEX

# Status strings; equal to schemas.messages.TrackStatus values (checked by a test).
TRACKING = "tracking"
COASTING = "coasting"
LOST = "lost"


def _diag(values: tuple[float, ...]) -> np.ndarray:
    m = np.diag(np.asarray(values, dtype=np.float64))
    m.setflags(write=False)
    return m


# Defaults measured by ``padland eval vision`` and a rendered descent (docs/readme-eval-vision.md).
# R: the detector backends' observation error against the renderer's truth, 0.5-8 m: robust
# std 0.01-0.06 px at a 3.5 m hover, but a pose-dependent bias of up to ~0.5 px that changes as
# the vehicle moves, and up to ~0.5 px / 0.3 deg for the feature backend on low-texture pads.
R_STD = (0.5, 0.5, 0.5, 0.5, 0.005)  # [px, px, px, px, rad] one standard deviation
# q: spectral densities of the white-noise acceleration of x_c, y_c, O_w, O_h, theta. Sized on
# a rendered 4 m -> 0.4 m descent with 0.25 m lateral sway and a 0.3 rad/s turn: O_w and O_h
# accelerate by ~2 f s v_z^2 / h^3 (~1000 px/s^2 at 0.5 m), the centroid by f a / h. With
# these values no valid observation of that descent fell outside the gate (with 400 px^2/s^3
# for all, 4 of 179 did and the normalised innovations of O_w, O_h peaked at 5.4).
# A body-fixed camera adds the vehicle's rotation: 5-10 deg of tilt reached in the 0.12 s
# attitude response moves the centroid 18-36 px within a frame or two (~1000-3000 px/s^2).
# With 2000 px^2/s^3 the gate rejected those observations in the ``default`` scenario, the
# track ran off on its velocity and the landing oscillated until it reinitialised (seeds 1 and 4
# never landed); 2e5 and 2e6 both landed seeds 1-4, 2e6 faster (16.2 s vs 20.4 s on seed 4).
Q_ACCEL = (2.0e6, 2.0e6, 20000.0, 20000.0, 0.2)  # [px^2/s^3 x4, rad^2/s^3]
# P0 at (re-)initialisation: the first observation's own noise for the quantities; for the
# rates, the largest expected: the pad crossing the image or growing during the descent
# (~200 px/s) and the vehicle's yaw rate (~1 rad/s).
P0_RATE_STD = (200.0, 200.0, 200.0, 200.0, 1.0)  # [px/s x4, rad/s]
GATE_CHI2 = CHI2_5DOF[0.999]  # accepts 99.9 % of observations whose noise is as modelled
REINIT_AFTER_REJECTIONS = 5  # consecutive gated-out observations after which to re-initialise
# O_w and O_h are measured worse as the pad grows past the view: ``default`` scenario, seed 71,
# at 0.3 m with the pad 680-860 px wide (past every image edge), O_w grew 34 px in one frame
# where the descent had made 18-20 before and after; with R's 0.5 px alone the gate rejected 4
# frames in a row and the track coasted at the landing decision. Their std is therefore
# sqrt(R + (SIZE_STD_FRAC * size)^2): 1.2 px for a 60 px pad at 3.5 m, 14 px at 700 px.
SIZE_STD_FRAC = 0.02


@dataclass(frozen=True)
class TrackParams:
    """Parameters of :class:`PadTrack` (defaults: measured, see the constants above).

    Attributes:
        q_accel: spectral densities of the white-noise acceleration of the five quantities,
            shape (5,) [px^2/s^3 x4, rad^2/s^3]; Q(dt) is built from them every step
            (:func:`kalman.white_noise_acceleration_q`).
        R: observation noise covariance, shape (5, 5) [px^2 x4, rad^2].
        P0: covariance at (re-)initialisation, shape (10, 10) [px^2, rad^2, (px/s)^2,
            (rad/s)^2].
        tracking_max_age_s: "tracking" while the last valid observation is at most this old [s].
        lost_after_s: "coasting" up to this age, "lost" beyond it [s].
        gate_chi2: reject an observation whose squared Mahalanobis distance y' S^-1 y exceeds
            this (a chi-square quantile for 5 degrees of freedom, :data:`kalman.CHI2_5DOF`);
            None disables gating.
        reinit_after_rejections: the n-th consecutive observation beyond the gate re-initialises
            the track instead of being dropped (the pad really moved, e.g. re-acquired
            elsewhere, or the filter diverged); 1 re-initialises on every rejection.
        size_std_frac: a further std of O_w and O_h proportional to the observed size (adds
            ``(size_std_frac * O)^2`` to their R) [1].
    """

    q_accel: np.ndarray = field(default_factory=lambda: np.array(Q_ACCEL))
    R: np.ndarray = field(default_factory=lambda: _diag(tuple(s * s for s in R_STD)))  # noqa: N815
    P0: np.ndarray = field(  # noqa: N815
        default_factory=lambda: _diag(tuple(s * s for s in R_STD + P0_RATE_STD))
    )
    tracking_max_age_s: float = 0.25
    lost_after_s: float = 1.0
    gate_chi2: float | None = GATE_CHI2
    reinit_after_rejections: int = REINIT_AFTER_REJECTIONS
    size_std_frac: float = SIZE_STD_FRAC

    def __post_init__(self) -> None:
        for name, shape in (("q_accel", (DIM_Z,)), ("R", (DIM_Z, DIM_Z)),
                            ("P0", (DIM_X, DIM_X))):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
            object.__setattr__(self, name, value)
        if np.any(self.q_accel < 0.0):
            raise ValueError(f"q_accel must be >= 0, got {self.q_accel!r}")
        if not 0.0 <= self.tracking_max_age_s <= self.lost_after_s:
            raise ValueError(
                f"need 0 <= tracking_max_age_s <= lost_after_s, got "
                f"{self.tracking_max_age_s!r} and {self.lost_after_s!r}"
            )
        if self.gate_chi2 is not None and self.gate_chi2 <= 0.0:
            raise ValueError(f"gate_chi2 must be > 0 or None, got {self.gate_chi2!r}")
        if self.reinit_after_rejections < 1:
            raise ValueError(
                f"reinit_after_rejections must be >= 1, got {self.reinit_after_rejections!r}")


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
        reinitialised: this step's observation (re-)initialised the track.
    """

    x: np.ndarray
    P: np.ndarray  # noqa: N815
    status: str
    last_valid_age_s: float | None
    updated: bool = False
    ignored: bool = False
    mahalanobis: float | None = None
    reinitialised: bool = False


class PadTrack:
    """Tracks the pad from stamped observations (the paper's Algorithm 1, tracking part).

    * dt is the difference of consecutive stamps (never a fixed period).
    * The first valid z initialises x = [z, 0, 0, 0, 0, 0], P = P0; so does the first valid z
      after the track became lost, and the ``reinit_after_rejections``-th consecutive observation
      the gate rejects: nothing of the old track (rates, covariance, rejections) survives.
    * Every later step predicts (eqs. 6-7) with Q(dt) from the white-noise acceleration
      model; a step with a z also corrects (eqs. 8-12), with the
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
    * With ``gate_chi2`` set, an observation whose y' S^-1 y exceeds it is not applied (the
      step coasts); see above for what happens if the gate keeps rejecting.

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
        self._rejections = 0  # consecutive gated-out observations
        self._last = TrackEstimate(self._x.copy(), self._P.copy(), LOST, None)

    @property
    def last_stamp_s(self) -> float | None:
        """The stamp of the last step that was not ignored [s], None before any."""
        return self._last_stamp_s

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
        updated = reinitialised = False
        mahalanobis = None
        if z is not None and not self._active:
            self._initialise(z, stamp_s)
            updated = reinitialised = True
        elif self._active:
            assert dt_s is not None
            p = self.params
            self._x, self._P = kalman.predict(self._x, self._P, kalman.transition(dt_s),
                                              self._process_noise(dt_s))
            if z is not None:
                r = kalman.update(self._x, self._P, z, kalman.H, self._observation_noise(z),
                                  kalman.wrap_theta_residual)
                mahalanobis = r.mahalanobis
                if p.gate_chi2 is None or r.mahalanobis**2 <= p.gate_chi2:
                    self._x, self._P = r.x, r.P
                    self._last_valid_stamp_s = stamp_s
                    self._rejections = 0
                    updated = True
                elif self._rejections + 1 >= p.reinit_after_rejections:
                    self._initialise(z, stamp_s)
                    updated = reinitialised = True
                else:
                    self._rejections += 1
            self._x[THETA_INDEX] = fold_angle(self._x[THETA_INDEX])
        age_s = None if self._last_valid_stamp_s is None else stamp_s - self._last_valid_stamp_s
        status = self._status(age_s)
        if status == LOST:
            self._active = False
        self._last = TrackEstimate(
            self._x.copy(), self._P.copy(), status, age_s, updated=updated,
            mahalanobis=mahalanobis, reinitialised=reinitialised,
        )
        return self._last

    def _initialise(self, z: np.ndarray, stamp_s: float) -> None:
        """Start afresh at ``z``: x = [z, 0], P = P0, no rejections."""
        self._x = np.concatenate([z, np.zeros(DIM_Z)])
        self._x[THETA_INDEX] = fold_angle(self._x[THETA_INDEX])
        self._P = self.params.P0.copy()
        self._active = True
        self._rejections = 0
        self._last_valid_stamp_s = stamp_s

    def _observation_noise(self, z: np.ndarray) -> np.ndarray:
        """R for this observation: R plus the size-proportional part of O_w, O_h."""
        frac = self.params.size_std_frac
        if frac <= 0.0:
            return self.params.R
        R = self.params.R.copy()  # noqa: N806
        R[2, 2] += (frac * z[2]) ** 2
        R[3, 3] += (frac * z[3]) ** 2
        return R

    def _process_noise(self, dt_s: float) -> np.ndarray:
        """Q for a step of ``dt_s`` (white-noise acceleration)."""
        return kalman.white_noise_acceleration_q(dt_s, self.params.q_accel)

    def _status(self, age_s: float | None) -> str:
        """Status for the age of the last accepted observation."""
        if age_s is None or age_s > self.params.lost_after_s:
            return LOST
        if age_s <= self.params.tracking_max_age_s:
            return TRACKING
        return COASTING
