"""Camera effects: noise statistics, light and gain, gamma, motion blur, drops and stamp jitter.

Truth: the configured numbers through the documented formulas (computed here by hand), and the
geometry of a blurred edge.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from services.sim.camera_effects import CameraEffects, line_kernel
from services.sim.scenario import CameraConfig

H, W = 120, 160
QUIET = CameraConfig(width_px=W, height_px=H, exposure_s=0.0, illumination_variation=0.0,
                     read_noise=0.0, full_well=0.0, drop_probability=0.0, stamp_jitter_s=0.0,
                     distortion=())


def _effects(**kw) -> CameraEffects:
    return CameraEffects(dataclasses.replace(QUIET, **kw), W, H, 1)


def test_noise_has_the_shot_plus_read_variance() -> None:
    grey = np.full((H, W, 3), 128, np.uint8)
    fx = _effects(read_noise=2.0, full_well=3000.0)
    frames = np.stack([fx.apply(grey, 0.0).astype(float) for _ in range(30)])
    # sigma^2 = S * 255 / full_well + read^2 = 128 * 0.085 + 4 = 14.88 -> 3.857 grey levels.
    assert frames.mean() == pytest.approx(128.0, abs=0.1)
    assert frames.std() == pytest.approx(math.sqrt(128 * 255 / 3000 + 4), rel=0.03)
    assert not np.array_equal(frames[0], frames[1])  # fresh noise every frame


def test_low_light_with_gain_is_as_bright_but_noisier() -> None:
    grey = np.full((H, W, 3), 100, np.uint8)
    day = _effects(read_noise=1.0, full_well=6000.0).apply(grey, 0.0).astype(float)
    night = _effects(read_noise=1.0, full_well=6000.0, illumination=0.1,
                     gain=10.0).apply(grey, 0.0).astype(float)
    dark = _effects(illumination=0.25).apply(grey, 0.0)
    assert day.mean() == pytest.approx(100, abs=0.2) and night.mean() == pytest.approx(100, abs=1)
    # Night: gain 10 x sqrt(10 * 0.0425 + 1) = 11.9 grey levels against sqrt(100 * 0.0425 + 1).
    assert night.std() == pytest.approx(10 * math.sqrt(10 * 255 / 6000 + 1), rel=0.05)
    assert day.std() == pytest.approx(math.sqrt(100 * 255 / 6000 + 1), rel=0.05)
    assert np.all(dark == 25)


def test_gamma_and_illumination_change_over_time() -> None:
    grey = np.full((H, W, 3), 64, np.uint8)
    out = _effects(gamma=2.0).apply(grey, 0.0)
    assert np.all(out == round(255 * (64 / 255) ** 0.5))  # 127.8 -> 128
    fx = _effects(illumination_variation=0.2, illumination_period_s=8.0)
    assert fx.illumination(2.0) == pytest.approx(1.2) and fx.illumination(6.0) == pytest.approx(0.8)
    assert np.all(fx.apply(grey, 2.0) == round(64 * 1.2))


def test_motion_blur_spreads_an_edge_over_the_motion() -> None:
    kernel = line_kernel(8.0, 0.0)
    assert kernel.sum() == pytest.approx(1.0) and kernel.shape[0] % 2 == 1
    edge = np.zeros((H, W, 3), np.uint8)
    edge[:, W // 2:] = 200
    out = _effects(exposure_s=0.01).apply(edge, 0.0, blur_px=(8.0, 0.0))[H // 2, :, 0].astype(int)
    ramp = np.nonzero((out > 5) & (out < 195))[0]
    # A box blur of 8 px turns the step into a ramp about 8 px wide, centred on the edge.
    assert 7 <= len(ramp) <= 9 and abs(ramp.mean() - (W // 2 - 0.5)) <= 0.6
    assert np.array_equal(_effects(exposure_s=0.01).apply(edge, 0.0, (0.2, 0.1)), edge)
    vertical = _effects(exposure_s=0.01).apply(edge, 0.0, blur_px=(0.0, 8.0))
    assert np.array_equal(vertical[10:-10], edge[10:-10])  # motion along the edge: no blur


def test_drops_and_stamp_jitter_follow_their_settings() -> None:
    fx = _effects(drop_probability=0.1, stamp_jitter_s=0.002)
    drops = np.array([fx.dropped() for _ in range(20_000)])
    errors = np.array([fx.stamp_error_ns() for _ in range(20_000)]) / 1e9
    assert drops.mean() == pytest.approx(0.1, abs=0.007)
    assert errors.std() == pytest.approx(0.002, rel=0.03)
    assert np.abs(errors).max() <= 3 * 0.002 + 1e-9
    assert not _effects().dropped() and _effects().stamp_error_ns() == 0
