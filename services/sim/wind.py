"""Wind: a steady mean wind plus Dryden turbulence (MIL-F-8785C, low-altitude form), discretised.

Pure core (no Zenoh, no settings, no I/O); deterministic from its seed.

Model (MIL-F-8785C, also MIL-HDBK-1797; heights h in feet inside the formulas):

* Intensities: sigma_w = 0.1 W20 (W20: wind speed at 20 ft; 15 kt light, 30 kt moderate,
  45 kt severe turbulence), sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h) ** 0.4.
* Scale lengths: L_w = h, L_u = L_v = h / (0.177 + 0.000823 h) ** 1.2 (h >= 10 ft, the form's
  lower limit: lower heights use 10 ft).
* Spectra (V: the speed the turbulence passes the vehicle at), per component:
  Phi_u(w) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u w / V)^2),
  Phi_v(w) = sigma_v^2 (L_v / (pi V)) (1 + 3 (L_v w / V)^2) / (1 + (L_v w / V)^2)^2 (and w).
  Equivalently the autocorrelations R_u(tau) = sigma_u^2 exp(-tau / T_u) and
  R_v(tau) = sigma_v^2 (1 - tau / (2 T_v)) exp(-tau / T_v) with T = L / V.
* A hovering multicopter has no airspeed of its own, so the turbulence is taken to be carried
  past it by the mean wind (Taylor's frozen turbulence): V = max(mean wind, ``MIN_ADVECTION_MPS``).
  The scales are evaluated once, at ``reference_height_m``, so the process is stationary.

Discretisation is exact at the sample times for any step: u is an AR(1) process
(a = exp(-dt / T_u)); v and w are the second-order filter (1 + sqrt(3) T s) / (1 + T s)^2 driven by
white noise, whose state transition exp(A dt) and process noise Q = P - Ad P Ad' (P the
stationary covariance) are written in closed form. u is along the mean wind (the direction it
blows towards), v to its right, w down (NED).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from services.sim.scenario import WindConfig

FT_PER_M = 1.0 / 0.3048
MIN_HEIGHT_FT = 10.0  # [ft] lower limit of the low-altitude form
MIN_ADVECTION_MPS = 1.0  # [m/s] turbulence advection speed in calm air


def dryden_low_altitude(height_m: float, w20_mps: float) -> tuple[float, float, float, float]:
    """MIL-F-8785C low-altitude (sigma_u_mps, sigma_w_mps, L_u_m, L_w_m); sigma_v, L_v = u's."""
    h_ft = max(height_m * FT_PER_M, MIN_HEIGHT_FT)
    base = 0.177 + 0.000823 * h_ft
    sigma_w = 0.1 * w20_mps
    sigma_u = sigma_w / base ** 0.4
    l_w_m = h_ft / FT_PER_M
    l_u_m = h_ft / base ** 1.2 / FT_PER_M
    return sigma_u, sigma_w, l_u_m, l_w_m


class _SecondOrder:
    """Output of (1 + sqrt(3) T s) / (1 + T s)^2 with variance sigma^2, sampled every dt."""

    def __init__(self, sigma: float, t_s: float, dt_s: float) -> None:
        # x' = A x + B n, A = [[0, 1], [-1/T^2, -2/T]], B = [0, 1]', unit intensity:
        # stationary P = diag(T^3 / 4, T / 4); y = c (x1 / T^2 + sqrt(3) x2 / T), var y = c^2 / T.
        e = math.exp(-dt_s / t_s)
        self.ad = e * np.array([[1 + dt_s / t_s, dt_s], [-dt_s / t_s**2, 1 - dt_s / t_s]])
        p = np.diag([t_s**3 / 4, t_s / 4])
        q = p - self.ad @ p @ self.ad.T
        self.chol = np.linalg.cholesky(q)
        self.c = sigma * math.sqrt(t_s) * np.array([1 / t_s**2, math.sqrt(3) / t_s])
        self.x = np.zeros(2)

    def step(self, n: np.ndarray) -> float:
        """Advance one dt (n: two standard normals); returns the output."""
        self.x = self.ad @ self.x + self.chol @ n
        return float(self.c @ self.x)


class Wind:
    """Mean wind plus Dryden gusts in NED, advanced in fixed steps of ``dt_s``.

    Args:
        config: the scenario's wind section.
        seed: an int or :class:`numpy.random.SeedSequence`.
        dt_s: the turbulence sample period [s]; :meth:`advance` holds each sample for it.
    """

    def __init__(self, config: WindConfig, seed: int | np.random.SeedSequence,
                 dt_s: float = 0.01) -> None:
        self.config = config
        self.dt_s = dt_s
        self._rng = np.random.default_rng(seed)
        towards = math.radians(config.from_deg) + math.pi
        self._along = np.array([math.cos(towards), math.sin(towards), 0.0])
        self._right = np.array([-math.sin(towards), math.cos(towards), 0.0])
        self.mean_ned_mps = config.mean_mps * self._along
        sigma_u, sigma_w, l_u, l_w = dryden_low_altitude(config.reference_height_m,
                                                         config.turbulence_w20_mps)
        self.sigma_u_mps, self.sigma_w_mps = sigma_u, sigma_w
        self.advection_mps = max(config.mean_mps, MIN_ADVECTION_MPS)
        self.t_u_s, self.t_w_s = l_u / self.advection_mps, l_w / self.advection_mps
        self.gusty = config.turbulence_w20_mps > 0
        self._a_u = math.exp(-dt_s / self.t_u_s)
        self._v = _SecondOrder(sigma_u, self.t_u_s, dt_s)
        self._w = _SecondOrder(sigma_w, self.t_w_s, dt_s)
        # Start in the stationary distribution, so statistics hold from t = 0.
        n = self._rng.standard_normal(5) if self.gusty else np.zeros(5)
        self._u = sigma_u * float(n[0])
        for k, filt, t_s in ((1, self._v, self.t_u_s), (3, self._w, self.t_w_s)):
            filt.x = np.array([math.sqrt(t_s**3 / 4) * n[k], math.sqrt(t_s / 4) * n[k + 1]])
        self.gust_uvw_mps = np.array([self._u, float(self._v.c @ self._v.x),
                                      float(self._w.c @ self._w.x)])
        self._left_s = 0.0

    def velocity_ned_mps(self) -> np.ndarray:
        """The wind now (mean + gust), NED, shape (3,) [m/s] (a new array)."""
        g = self.gust_uvw_mps
        return self.mean_ned_mps + g[0] * self._along + g[1] * self._right \
            + np.array([0.0, 0.0, g[2]])

    def _sample(self) -> None:
        n = self._rng.standard_normal(5)
        self._u = self._a_u * self._u + self.sigma_u_mps * math.sqrt(1 - self._a_u**2) * n[0]
        self.gust_uvw_mps = np.array([self._u, self._v.step(n[1:3]), self._w.step(n[3:5])])

    def advance(self, dt_s: float) -> np.ndarray:
        """Move on by ``dt_s`` (new samples every ``self.dt_s``); returns the wind now, NED."""
        if self.gusty:
            self._left_s -= dt_s
            while self._left_s < -1e-12:
                self._sample()
                self._left_s += self.dt_s
        return self.velocity_ned_mps()
