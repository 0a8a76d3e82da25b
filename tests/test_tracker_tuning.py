"""The tuned tracker: chi-square gate, Q(dt), re-initialisation (truth: scipy, filterpy)."""


import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from scipy.stats import chi2

from services.tracker import kalman
from services.tracker.kalman import CHI2_5DOF, white_noise_acceleration_q
from services.tracker.track import P0_RATE_STD, R_STD, PadTrack, TrackParams


def test_chi2_constants_are_the_5_dof_quantiles():
    for p, value in CHI2_5DOF.items():
        assert value == pytest.approx(chi2.ppf(p, df=5), abs=1e-3)


def test_q_of_dt_is_filterpy_continuous_white_noise_per_axis():
    q_accel = np.array([400.0, 300.0, 200.0, 100.0, 0.05])
    for dt_s in (0.01, 0.05, 0.333):
        Q = white_noise_acceleration_q(dt_s, q_accel)
        for i, q in enumerate(q_accel):
            block = Q[np.ix_([i, i + 5], [i, i + 5])]
            np.testing.assert_allclose(block, Q_continuous_white_noise(2, dt_s, q), rtol=1e-12)
        off = Q.copy()
        for i in range(5):
            off[np.ix_([i, i + 5], [i, i + 5])] = 0.0
        assert not off.any()  # the five quantities are independent


def _coast(rate_hz, duration_s, params):
    trk = PadTrack(params)
    trk.step(0.0, np.array([320.0, 240.0, 100.0, 100.0, 0.1]))
    n = int(round(duration_s * rate_hz))
    for k in range(1, n + 1):
        est = trk.step(k / rate_hz, None)
    return est


def test_covariance_after_one_second_does_not_depend_on_the_frame_rate():
    p = TrackParams(lost_after_s=2.0)
    at_20, at_40 = _coast(20.0, 1.0, p), _coast(40.0, 1.0, p)
    assert at_20.status == at_40.status == "coasting"
    np.testing.assert_allclose(at_40.P, at_20.P, rtol=1e-9)
    # ... and equals one prediction over the whole second (the exact discretisation composes):
    F = kalman.transition(1.0)
    Q = white_noise_acceleration_q(1.0, p.q_accel)
    _, p_one_step = kalman.predict(np.zeros(10), p.P0, F, Q)
    np.testing.assert_allclose(at_20.P, p_one_step, rtol=1e-9)


def test_gate_accepts_99_percent_of_inliers_at_the_modelled_noise():
    # A pad wandering with the white-noise acceleration the filter assumes, seen with noise of
    # the measured standard deviations (R_STD) at 20 Hz: the chi-square gate must keep >= 99 %.
    rng = np.random.default_rng(11)
    p = TrackParams()
    trk = PadTrack(p)
    dt_s = 0.05
    truth = np.array([320.0, 240.0, 120.0, 120.0, 0.1])
    rate = np.zeros(5)
    # exact sampling of the continuous model over dt: [position, rate] increments ~ N(0, Q_i)
    chol = [np.linalg.cholesky(Q_continuous_white_noise(2, dt_s, q)) for q in p.q_accel]
    accepted = total = 0
    for k in range(3000):
        for i in range(5):
            w = chol[i] @ rng.standard_normal(2)
            truth[i] += rate[i] * dt_s + w[0]
            rate[i] += w[1]
        est = trk.step(k * dt_s, truth + rng.normal(0.0, R_STD))
        if k > 20:
            total += 1
            accepted += int(est.updated and not est.reinitialised)
    assert accepted / total >= 0.99


# The centroid's q for a level (gimbal) camera, where only the vehicle's translation moves the
# pad: the gate then catches wrong matches ~30 px away. The default q admits the body-fixed
# camera's tilt (tens of px per frame), so its gate catches only gross outliers (below).
LEVEL_CAMERA_Q = np.array([2000.0, 2000.0, 20000.0, 20000.0, 0.2])


@pytest.mark.parametrize(("q_accel", "offset_px", "drift_px"), [
    (LEVEL_CAMERA_Q, (25.0, -18.0, 6.0, 0.0, 0.0), 0.5),  # a wrong match ~30 px away
    (None, (150.0, -110.0, 6.0, 0.0, 0.0), 2.0),  # default q: a wrong match ~190 px away
])
def test_gate_rejects_an_injected_outlier_and_keeps_tracking(q_accel, offset_px, drift_px):
    rng = np.random.default_rng(2)
    trk = PadTrack() if q_accel is None else PadTrack(TrackParams(q_accel=q_accel))
    z0 = np.array([300.0, 200.0, 90.0, 90.0, 0.2])
    for k in range(40):
        trk.step(k * 0.05, z0 + rng.normal(0.0, R_STD))
    before = trk.estimate
    outlier = z0 + np.array(offset_px)
    est = trk.step(2.0, outlier)
    assert not est.updated and est.mahalanobis**2 > CHI2_5DOF[0.999]
    # The estimate did not jump towards it: it moved by its own prediction only (0.23 px with the
    # level camera's q, 1.27 px with the default's, measured).
    assert abs(est.x[0] - before.x[0]) < drift_px
    est = trk.step(2.05, z0 + rng.normal(0.0, R_STD))
    assert est.updated and est.status == "tracking"


def test_reinitialises_cleanly_after_a_loss():
    trk = PadTrack()
    for k in range(20):  # learn a motion of 100 px/s
        trk.step(k * 0.05, np.array([100.0 + 5.0 * k, 200.0, 80.0, 80.0, 0.0]))
    assert trk.estimate.x[5] > 50.0
    t = 19 * 0.05
    while trk.estimate.status != "lost":
        t += 0.05
        trk.step(t, None)
    z = np.array([500.0, 100.0, 60.0, 61.0, -0.3])
    est = trk.step(t + 0.05, z)
    assert est.reinitialised and est.updated and est.status == "tracking"
    np.testing.assert_array_equal(est.x, np.concatenate([z, np.zeros(5)]))  # no stale rate
    np.testing.assert_array_equal(est.P, np.diag(np.square(R_STD + P0_RATE_STD)))
    # The rate is learnt again quickly (large rate P0): 0.5 s of a 60 px/s motion.
    for k in range(1, 11):
        est = trk.step(t + 0.05 + 0.05 * k, z + np.array([3.0 * k, 0, 0, 0, 0]))
    assert est.x[5] == pytest.approx(60.0, rel=0.15)


def test_a_pad_that_really_moved_reinitialises_after_consecutive_rejections():
    p = TrackParams(reinit_after_rejections=3, q_accel=LEVEL_CAMERA_Q)
    trk = PadTrack(p)
    z = np.array([300.0, 200.0, 90.0, 90.0, 0.0])
    for k in range(20):
        trk.step(k * 0.05, z)
    moved = z + np.array([120.0, 40.0, 0.0, 0.0, 0.0])
    results = [trk.step(1.0 + 0.05 * k, moved) for k in range(3)]
    assert [r.updated for r in results] == [False, False, True]
    assert results[-1].reinitialised
    np.testing.assert_array_equal(results[-1].x[:5], moved)
