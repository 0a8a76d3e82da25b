"""The tracker core: eqs. (6)-(12) by hand, against filterpy, theta wrap, status and dt."""

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from schemas.angles import fold_angle
from schemas.messages import TrackStatus
from services.tracker import track
from services.tracker.kalman import (
    H,
    predict,
    transition,
    update,
    white_noise_acceleration_q,
    wrap_theta_residual,
)
from services.tracker.track import PadTrack, TrackParams

DEG = math.pi / 180.0


def test_transition_matrix():
    F = transition(0.04)
    np.testing.assert_array_equal(F[:5, :5], np.eye(5))
    np.testing.assert_array_equal(F[:5, 5:], 0.04 * np.eye(5))
    np.testing.assert_array_equal(F[5:, :5], np.zeros((5, 5)))
    np.testing.assert_array_equal(F[5:, 5:], np.eye(5))
    np.testing.assert_array_equal(H, np.hstack([np.eye(5), np.zeros((5, 5))]))


def test_one_step_against_equations_6_to_12_by_hand():
    # Each coordinate is an independent [position, rate] pair. With P = diag(4 pos, 1 rate),
    # Q = 0.5 I, R = 1 I, dt = 0.5, x = [10, rate 2] and z = 12:
    #   eq 6:  x_pos = 10 + 0.5 * 2 = 11, x_rate = 2
    #   eq 7:  P_pp = 4 + 0.25 * 1 + 0.5 = 4.75, P_pr = 0.5 * 1 = 0.5, P_rr = 1 + 0.5 = 1.5
    #   eq 8:  y = 12 - 11 = 1
    #   eq 9:  S = 4.75 + 1 = 5.75
    #   eq 10: K_pos = 4.75 / 5.75, K_rate = 0.5 / 5.75
    #   eq 11: x_pos = 11 + 4.75 / 5.75, x_rate = 2 + 0.5 / 5.75
    #   eq 12: P_pp = (1 - K_pos) 4.75 = 4.75 / 5.75, P_pr = (1 - K_pos) 0.5 = 0.5 / 5.75,
    #          P_rr = 1.5 - K_rate * 0.5 = 1.5 - 0.25 / 5.75
    x = np.array([10.0] * 5 + [2.0] * 5)
    P = np.diag([4.0] * 5 + [1.0] * 5)
    x_prior, P_prior = predict(x, P, transition(0.5), 0.5 * np.eye(10))
    np.testing.assert_allclose(x_prior, [11.0] * 5 + [2.0] * 5)
    np.testing.assert_allclose(np.diag(P_prior), [4.75] * 5 + [1.5] * 5)
    np.testing.assert_allclose(np.diag(P_prior, 5), [0.5] * 5)
    r = update(x_prior, P_prior, np.full(5, 12.0), H, np.eye(5))
    np.testing.assert_allclose(r.y, np.ones(5))
    np.testing.assert_allclose(r.S, 5.75 * np.eye(5))
    np.testing.assert_allclose(np.diag(r.K), [4.75 / 5.75] * 5)
    np.testing.assert_allclose(np.diag(r.K, -5), [0.5 / 5.75] * 5)
    np.testing.assert_allclose(r.x, [11.0 + 4.75 / 5.75] * 5 + [2.0 + 0.5 / 5.75] * 5)
    np.testing.assert_allclose(np.diag(r.P), [4.75 / 5.75] * 5 + [1.5 - 0.25 / 5.75] * 5)
    np.testing.assert_allclose(np.diag(r.P, 5), [0.5 / 5.75] * 5)
    np.testing.assert_allclose(r.P, r.P.T)
    # Mahalanobis: sqrt(5 * 1^2 / 5.75)
    assert r.mahalanobis == pytest.approx(math.sqrt(5.0 / 5.75))


def test_theta_residual_is_wrapped():
    y = wrap_theta_residual(np.array([0, 0, 0, 0, -44 * DEG]), np.array([0, 0, 0, 0, 44 * DEG]))
    assert y[4] == pytest.approx(2 * DEG)
    r = update(np.zeros(10), np.eye(10), np.array([0, 0, 0, 0, -44 * DEG]),
               H, np.eye(5), residual=lambda z, hx: np.zeros(5))
    np.testing.assert_array_equal(r.x, np.zeros(10))  # the residual function is used


def test_track_matches_filterpy_over_200_steps_with_varying_dt():
    rng = np.random.default_rng(7)
    p = TrackParams(gate_chi2=None)  # filterpy has no gate
    trk = PadTrack(p)
    kf = KalmanFilter(dim_x=10, dim_z=5)
    kf.H = H.copy()
    kf.R = p.R.copy()
    stamp_s = 100.0
    truth = np.array([320.0, 240.0, 120.0, 118.0, 0.1])
    rate = np.array([15.0, -8.0, 3.0, 3.0, 0.01])
    for i in range(200):
        dt_s = float(rng.uniform(0.02, 0.15))
        stamp_s += dt_s
        truth = truth + rate * dt_s
        z = truth + rng.normal(0.0, [0.5, 0.5, 0.3, 0.3, 0.002])
        if i > 0 and rng.random() < 0.15:
            z = None  # a frame without a detection: coast
        est = trk.step(stamp_s, z)
        if i == 0:
            kf.x = np.concatenate([z, np.zeros(5)])
            kf.P = p.P0.copy()
        else:
            kf.F = transition(dt_s)
            kf.Q = white_noise_acceleration_q(dt_s, p.q_accel)
            kf.predict()
            if z is not None:
                # R of this observation: the sizes' std grows by size_std_frac of the size
                extra = np.diag([0.0, 0.0, (p.size_std_frac * z[2]) ** 2,
                                 (p.size_std_frac * z[3]) ** 2, 0.0])
                kf.update(z, R=p.R + extra)
        np.testing.assert_allclose(est.x, kf.x, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(est.P, kf.P, rtol=1e-12, atol=1e-9)
        assert est.status in ("tracking", "coasting")
    assert abs(truth[4]) < math.pi / 4  # no wrap in this sequence: filterpy has none


def theta_errors(start_deg):
    """Track a pad turning at 10 deg/s for 2 s from start_deg; folded errors [rad]."""
    trk = PadTrack()
    errors = []
    for i in range(101):
        t_s = i * 0.02
        theta = fold_angle((start_deg + 10.0 * t_s) * DEG)
        est = trk.step(t_s, np.array([320.0, 240.0, 100.0, 100.0, theta]))
        assert -math.pi / 4 <= est.x[4] < math.pi / 4
        errors.append(fold_angle(est.x[4] - theta))
    return np.asarray(errors), est


def test_theta_estimate_follows_through_the_45_degree_wrap():
    across, est = theta_errors(35.0)  # 35 -> 55 deg: the observation wraps +45 -> -45 at 1 s
    away, _ = theta_errors(-10.0)  # -10 -> 10 deg: no wrap
    assert np.max(np.abs(across)) < 3 * DEG  # no 90 deg transient (just the filter's lag)
    # the wrap is invisible: the same error history as a turn far from the wrap
    np.testing.assert_allclose(across, away, atol=1e-9)
    assert est.x[4] == pytest.approx(-35 * DEG, abs=3 * DEG)  # 55 deg reads -35 deg


def test_status_by_age_and_reinit_after_loss():
    trk = PadTrack()  # tracking <= 0.25 s, coasting <= 1.0 s, lost beyond
    z = np.array([100.0, 50.0, 80.0, 80.0, 0.0])
    first = trk.step(10.0, None)
    assert first.status == "lost" and first.last_valid_age_s is None
    assert trk.step(10.1, z).status == "tracking"
    est = trk.step(10.35, None)
    assert est.status == "tracking" and est.last_valid_age_s == pytest.approx(0.25)
    est = trk.step(10.4, None)
    assert est.status == "coasting" and est.last_valid_age_s == pytest.approx(0.3)
    assert trk.step(11.1, None).status == "coasting"
    lost = trk.step(11.2, None)
    assert lost.status == "lost" and lost.last_valid_age_s == pytest.approx(1.1)
    assert trk.step(12.0, None).x == pytest.approx(lost.x)  # frozen while lost
    z2 = np.array([400.0, 300.0, 60.0, 61.0, 0.2])
    est = trk.step(12.5, z2)
    assert est.status == "tracking" and est.last_valid_age_s == 0.0
    np.testing.assert_array_equal(est.x, np.concatenate([z2, np.zeros(5)]))  # re-initialised
    np.testing.assert_array_equal(est.P, TrackParams().P0)


def test_non_increasing_stamp_is_ignored():
    trk = PadTrack()
    z = np.array([100.0, 50.0, 80.0, 80.0, 0.0])
    trk.step(1.0, z)
    before = trk.step(1.1, z + 1.0)
    for stamp_s in (1.1, 1.05):  # duplicate, then out of order
        est = trk.step(stamp_s, z + 50.0)
        assert est.ignored
        np.testing.assert_array_equal(est.x, before.x)
        np.testing.assert_array_equal(est.P, before.P)
    after = trk.step(1.2, z + 2.0)
    assert not after.ignored and after.updated


def test_coasting_prediction_uses_the_real_gap():
    p = TrackParams(P0=np.diag([2.0] * 5 + [100.0] * 5))
    trk = PadTrack(p)
    for i in range(30):  # learn a 20 px/s drift in x
        est = trk.step(i * 0.05, np.array([100.0 + 20.0 * i * 0.05, 50, 80, 80, 0]))
    x_before = est.x[0]
    est = trk.step(29 * 0.05 + 0.6, None)  # a 0.6 s gap
    assert est.status == "coasting"
    assert est.x[0] - x_before == pytest.approx(20.0 * 0.6, rel=0.05)


def test_irregular_stamps_are_honoured():
    # A target moving at 40 px/s sampled with irregular stamps; the model has to do the work
    # (noisy position, confident motion), so a filter using the wrong dt is biased.
    p = TrackParams(q_accel=np.full(5, 0.1), R=np.diag([4.0] * 4 + [1e-2]),
                    P0=np.diag([4.0] * 5 + [400.0] * 5), gate_chi2=None)
    rng = np.random.default_rng(3)
    dts = rng.choice([0.02, 0.2], size=300)  # a mix of fast and slow frames
    stamps = np.cumsum(dts)

    def run(stamps_used):
        trk = PadTrack(p)
        errors = []
        noise = np.random.default_rng(11)
        for t_true, t_used in zip(stamps, stamps_used, strict=True):
            z = np.array([100.0 + 40.0 * t_true, 200.0, 90.0, 90.0, 0.0])
            z[:4] += noise.normal(0.0, 2.0, 4)
            est = trk.step(float(t_used), z)
            errors.append(est.x[0] - (100.0 + 40.0 * t_true))
        return np.asarray(errors[100:]), est

    errors, est = run(stamps)
    assert abs(errors.mean()) < 0.5  # small bias [px]
    assert est.x[5] == pytest.approx(40.0, abs=3.0)  # the rate [px/s]
    wrong, _ = run(np.arange(1, len(stamps) + 1) * 0.1)  # what a fixed 0.1 s filter sees
    assert np.sqrt(np.mean(wrong**2)) > 3.0 * np.sqrt(np.mean(errors**2))


def test_gate_rejects_outliers_when_enabled():
    z = np.array([100.0, 50.0, 80.0, 80.0, 0.0])
    outlier = z + np.array([200.0, 0, 0, 0, 0])
    for gate, accepted in ((None, True), (25.0, False)):
        trk = PadTrack(TrackParams(gate_chi2=gate))
        for i in range(5):
            trk.step(i * 0.05, z)
        est = trk.step(0.25, outlier)
        assert est.updated is accepted
        assert est.mahalanobis > 5.0
        assert (abs(est.x[0] - 100.0) < 1.0) is not accepted


def test_status_strings_match_the_schema():
    assert {track.TRACKING, track.COASTING, track.LOST} == {s.value for s in TrackStatus}
    assert track.TRACKING == TrackStatus.TRACKING.value
    assert track.COASTING == TrackStatus.COASTING.value
    assert track.LOST == TrackStatus.LOST.value


def test_bad_params_and_inputs_are_refused():
    with pytest.raises(ValueError, match="q_accel"):
        TrackParams(q_accel=np.eye(3))
    with pytest.raises(ValueError, match="lost_after_s"):
        TrackParams(tracking_max_age_s=2.0, lost_after_s=1.0)
    with pytest.raises(ValueError, match="z must be"):
        PadTrack().step(0.0, np.array([1.0, 2.0]))


def test_a_pad_growing_past_the_view_near_the_ground_is_not_gated_out():
    """The last 0.3 m of a descent at 0.2 m/s, as the ``default`` scenario's seed 71 measured it:
    O = f L / h (f 205.5 px, L 1 m) grows 20-40 px per frame, and the size measured on a pad past
    every image edge jumps by up to 15 px more than that (a dropped frame before it). The sizes'
    R then grows with the size; without that the gate rejected such frames in a row."""
    f_px, stamp_s, h_m = 205.5, 50.0, 0.5
    z_at = lambda h, jump: np.array([320.0, 240.0, f_px / h + jump, f_px / h + jump, 0.0])  # noqa: E731
    runs = {}
    for frac in (TrackParams().size_std_frac, 0.0):
        trk, rejected, t, h = PadTrack(TrackParams(size_std_frac=frac)), 0, stamp_s, h_m
        for i in range(25):  # down to 0.25 m
            t, h = t + 0.05, h - 0.2 * 0.05
            if i == 18:
                continue  # a dropped frame
            est = trk.step(t, z_at(h, 15.0 if i in (19, 20) else 0.0))
            rejected += not est.updated
        runs[frac] = rejected
        assert f_px / h > 640  # the pad is wider than the image at the end
    assert runs[TrackParams().size_std_frac] == 0
    assert runs[0.0] >= 2
