"""The controller's PID: discrete equations by hand, limits, anti-windup, reset, varying dt."""

from __future__ import annotations

import math

import pytest

from services.controller.pid import Pid, PidGains
from services.controller.presets import PRESETS


def test_proportional_only() -> None:
    pid = Pid(PidGains(kp=2.0), -100, 100)
    assert pid.update(3.0, 0.1) == pytest.approx(6.0)
    assert pid.update(-1.0, 0.1) == pytest.approx(-2.0)


def test_trapezoidal_integral_by_hand() -> None:
    pid = Pid(PidGains(kp=0.0, ki=2.0), -100, 100)
    assert pid.update(1.0, 0.5) == 0.0  # first sample: no interval yet
    # i1 = 0 + 2 * 0.1/2 * (3 + 1) = 0.4
    assert pid.update(3.0, 0.1) == pytest.approx(0.4)
    # i2 = 0.4 + 2 * 0.3/2 * (-1 + 3) = 1.0   (dt varies)
    assert pid.update(-1.0, 0.3) == pytest.approx(1.0)


def test_trapezoidal_derivative_pure_and_filtered_by_hand() -> None:
    pure = Pid(PidGains(kp=0.0, kd=1.0, tau_d_s=0.0), -100, 100)
    assert pure.update(0.0, 0.1) == 0.0
    # d1 = -0 + 2*1/0.1 * (1 - 0) = 20 ; d2 = -20 + 2/0.1 * (1 - 1) = -20 (the z=-1 pole)
    assert pure.update(1.0, 0.1) == pytest.approx(20.0)
    assert pure.update(1.0, 0.1) == pytest.approx(-20.0)
    filt = Pid(PidGains(kp=0.0, kd=1.0, tau_d_s=0.1), -100, 100)
    filt.update(0.0, 0.05)
    # a = (0.2 - 0.05)/(0.2 + 0.05) = 0.6, b = 2/(0.25) = 8
    assert filt.update(1.0, 0.05) == pytest.approx(8.0)  # 0.6*0 + 8*1
    assert filt.update(1.0, 0.05) == pytest.approx(4.8)  # 0.6*8 + 0
    # varying dt: a = (0.2-0.1)/(0.3) = 1/3, b = 2/0.3
    assert filt.update(2.0, 0.1) == pytest.approx(4.8 / 3 + 2 / 0.3)


def test_full_pid_sum() -> None:
    pid = Pid(PidGains(kp=1.0, ki=1.0, kd=0.5, tau_d_s=0.05), -100, 100)
    pid.update(2.0, 0.1)
    u = pid.update(4.0, 0.1)
    i = 0.1 / 2 * (4 + 2)
    d = 2 * 0.5 / (0.1 + 0.1) * (4 - 2)
    assert u == pytest.approx(4.0 + i + d)


def test_limits_and_antiwindup_recovery() -> None:
    hard = Pid(PidGains(kp=0.1), -1.0, 1.0)
    assert hard.update(20.0, 0.05) == 1.0 and hard.saturated
    assert hard.update(-20.0, 0.05) == -1.0
    pid = Pid(PidGains(kp=0.05, ki=1.0), -1.0, 1.0)
    for _ in range(400):  # 20 s at e = 10: an unclamped integral would reach 200
        u = pid.update(10.0, 0.05)
    assert u == pytest.approx(1.0, abs=0.5)
    assert pid.integral < 0.5 + 1.0 * 0.05 * 10  # stopped growing one step after the limit
    i_sat = pid.integral
    pid.update(10.0, 0.05)
    assert pid.integral == pytest.approx(i_sat)
    # error reverses: out of saturation at once, and negative within a few samples
    outputs = [pid.update(-2.0, 0.05) for _ in range(20)]
    assert outputs[0] < 1.0
    assert outputs[-1] < 0.0


def test_reset_forgets_everything() -> None:
    pid = Pid(PidGains(kp=1.0, ki=1.0, kd=1.0), -10, 10)
    pid.update(1.0, 0.1)
    pid.update(2.0, 0.1)
    pid.reset()
    assert (pid.integral, pid.derivative, pid.output, pid.primed) == (0.0, 0.0, 0.0, False)
    assert pid.update(3.0, 123.0) == pytest.approx(3.0)  # no D kick, no I step after reset


def test_bad_inputs_raise() -> None:
    pid = Pid(PidGains(kp=1.0), -1, 1)
    pid.update(0.0, 0.1)
    with pytest.raises(ValueError):
        pid.update(1.0, 0.0)
    with pytest.raises(ValueError):
        pid.update(float("nan"), 0.1)
    with pytest.raises(ValueError):
        Pid(PidGains(kp=1.0), 1, -1)
    with pytest.raises(ValueError):
        PidGains(kp=-1.0)


def test_presets_say_what_they_are() -> None:
    assert set(PRESETS) == {"original", "p", "pd", "pid"}
    for name in ("p", "pd", "pid"):  # ours, and they say so
        assert "this project's" in PRESETS[name].description
    assert PRESETS["p"].x.ki == 0 and PRESETS["p"].x.kd == 0
    assert PRESETS["pd"].x.kd > 0 and PRESETS["pd"].x.ki == 0
    assert PRESETS["pid"].x.ki > 0 and PRESETS["pid"].x.kd > 0


def test_original_preset_is_the_original_implementations() -> None:
    """Numbers from the issue (the original's final gains); its yaw loop in degrees."""
    o = PRESETS["original"]
    assert (o.x.kp, o.x.ki, o.x.kd) == (0.00234375, 0.00046875, 0.0)
    assert (o.y.kp, o.y.ki, o.y.kd) == (0.003125, 0.00046875, 0.0)
    assert (o.max_xy_speed_mps, o.max_yaw_rate_radps) == (0.75, 0.35)
    assert not o.height_scaled_gains
    assert (o.descent.step_m, o.descent.per_frame, o.descent.square_tol_px,
            o.descent.land_height_m) == (0.025, True, 0.5, 0.35)
    # The original's yaw: u = kp*e + kp*kd*(e - e_prev)/dt with e in degrees, u in rad/s.
    e0_deg, e1_deg, dt = 10.0, 12.0, 0.05
    original = 0.004 * e1_deg + 0.004 * 0.0008 * (e1_deg - e0_deg) / dt
    pid = Pid(o.yaw, -10.0, 10.0)
    pid.update(math.radians(e0_deg), dt)
    assert pid.update(math.radians(e1_deg), dt) == pytest.approx(original, rel=1e-12)
    assert Pid(o.x, -1, 1).update(100.0, dt) == pytest.approx(0.00234375 * 100.0)


def test_integral_separation_holds_the_integral() -> None:
    """By hand: ki 2, errors 1 then 3 at T 0.1: i = 2 * 0.1/2 * (1 + 3) = 0.4; held while not
    integrating (u = kp e + 0.4), then it goes on from there: + 2 * 0.1/2 * (5 + 5) = 1.0."""
    pid = Pid(PidGains(kp=1.0, ki=2.0, kd=0.0), -10.0, 10.0)
    pid.update(1.0, 0.1)
    pid.update(3.0, 0.1)
    assert pid.integral == pytest.approx(0.4)
    assert pid.update(3.0, 0.1, integrate=False) == pytest.approx(3.0 + 0.4)
    assert pid.update(5.0, 0.1, integrate=False) == pytest.approx(5.0 + 0.4)
    assert pid.update(5.0, 0.1) == pytest.approx(5.0 + 0.4 + 2.0 * 0.05 * 10.0)
