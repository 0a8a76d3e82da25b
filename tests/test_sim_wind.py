"""Dryden turbulence: MIL-F-8785C intensities and scales, variance and correlation of the gusts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim.scenario import WindConfig
from services.sim.wind import Wind, dryden_low_altitude


def test_low_altitude_intensities_and_scales_by_hand() -> None:
    # h = 5 m = 16.404 ft: 0.177 + 0.000823 h = 0.190501; ^0.4 = 0.515179; ^1.2 = 0.136734.
    sigma_u, sigma_w, l_u, l_w = dryden_low_altitude(5.0, 10.0)
    assert sigma_w == pytest.approx(1.0)  # 0.1 W20
    assert sigma_u == pytest.approx(1.0 / 0.515179, rel=1e-4)
    assert l_u == pytest.approx(16.4042 / 0.136734 * 0.3048, rel=1e-4)
    assert l_w == pytest.approx(5.0, rel=1e-6)
    # Below 10 ft the form's lower limit is used.
    assert dryden_low_altitude(1.0, 10.0) == dryden_low_altitude(3.048, 10.0)


def _series(seed: int, n: int, dt_s: float) -> tuple[Wind, np.ndarray]:
    wind = Wind(WindConfig(mean_mps=10.0, from_deg=0.0, turbulence_w20_mps=10.0,
                           reference_height_m=5.0), seed, dt_s=dt_s)
    out = np.empty((n, 3))
    for i in range(n):
        out[i] = wind.advance(dt_s)
    return wind, out


def _autocorrelation(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.mean(x[:-lag] * x[lag:]) / np.mean(x * x))


def test_gusts_have_the_dryden_variance_and_correlation() -> None:
    dt_s = 0.05
    wind, w = _series(3, 80_000, dt_s)  # 4000 s: ~550 correlation times of u
    # Wind from north blows south: u (along) is -north, v (right of south) is -east.
    u, v, d = -w[:, 0] - 10.0, -w[:, 1], w[:, 2]
    assert np.mean(w[:, 0]) == pytest.approx(-10.0, abs=0.3)
    assert np.std(u) == pytest.approx(wind.sigma_u_mps, rel=0.08)
    assert np.std(v) == pytest.approx(wind.sigma_u_mps, rel=0.08)
    assert np.std(d) == pytest.approx(wind.sigma_w_mps, rel=0.03)
    # R_u(tau) = exp(-tau / T); R_v(tau) = (1 - tau / 2T) exp(-tau / T) (zero at 2T).
    t_u, t_w = wind.t_u_s, wind.t_w_s
    assert _autocorrelation(u, round(t_u / dt_s)) == pytest.approx(math.exp(-1), abs=0.05)
    assert _autocorrelation(v, round(t_u / dt_s)) == pytest.approx(0.5 * math.exp(-1), abs=0.05)
    assert _autocorrelation(v, round(2 * t_u / dt_s)) == pytest.approx(0.0, abs=0.05)
    for k in (1, 2):
        want = (1 - k / 2) * math.exp(-k)
        assert _autocorrelation(d, round(k * t_w / dt_s)) == pytest.approx(want, abs=0.02)


def test_same_seed_same_wind_and_calm_is_calm() -> None:
    a, b, c = (_series(s, 200, 0.01)[1] for s in (5, 5, 6))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    calm = Wind(WindConfig(mean_mps=0.0, turbulence_w20_mps=0.0), 1)
    assert not np.any(calm.advance(1.0))
    steady = Wind(WindConfig(mean_mps=2.0, from_deg=270.0, turbulence_w20_mps=0.0), 1)
    assert steady.advance(0.5) == pytest.approx([0.0, 2.0, 0.0])  # from the west: to the east
