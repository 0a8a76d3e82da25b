"""What a real camera does to the rendered scene: light, exposure, noise, blur, drops, jitter.

Pure core (no Zenoh, no settings, no I/O); deterministic from its seed. Vectorised (OpenCV and
numpy on whole images, no Python loops over pixels).

The rendered image is taken as the scene's radiance at nominal light (grey levels 0..255).
Per frame, in this order:

1. Motion blur: the image moves by ``blur_px`` (dx, dy) during the exposure (the caller projects
   the vehicle's motion over ``exposure_s``); the image is convolved with a line of that length
   and direction (skipped below 0.5 px).
2. Light and sensor: signal S = radiance * illumination(t), illumination(t) = ``illumination`` *
   (1 + ``illumination_variation`` sin(2 pi t / ``illumination_period_s``)) (passing clouds, the
   auto-exposure lagging behind). Shot noise of variance S * 255 / ``full_well`` and read noise
   of standard deviation ``read_noise`` [grey levels] are added, then multiplied by ``gain``.
3. Output: clipped to [0, 255] and encoded with ``gamma`` (value = 255 (D / 255) ^ (1 / gamma)).

Sensor noise is drawn from a bank of standard normals made once (twice the image's rows) and
read at a random row offset and sign each frame: fresh-looking noise at the cost of a view.
Defaults (:class:`services.sim.scenario.CameraConfig`): 8 ms exposure, illumination 1 +- 10 %
over 20 s, gain 1, gamma 1, read noise 1 grey level, full well 6000 e- (about 2.5 grey levels of
noise at mid grey), 1 % dropped frames, 1 ms stamp jitter.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from services.sim.scenario import CameraConfig

MIN_BLUR_PX = 0.5  # [px] shorter motion during the exposure is not rendered
MAX_BLUR_PX = 60.0  # [px] longer motion is clipped to this (kernel size bound)


def line_kernel(dx_px: float, dy_px: float) -> np.ndarray:
    """A normalised box blur along the segment -d/2 .. +d/2: odd square float32 kernel.

    The segment is sampled every 1/8 px and each sample splatted bilinearly, so a motion along
    an image axis blurs along that axis only.
    """
    length = math.hypot(dx_px, dy_px)
    if length > MAX_BLUR_PX:
        dx_px, dy_px = dx_px * MAX_BLUR_PX / length, dy_px * MAX_BLUR_PX / length
        length = MAX_BLUR_PX
    half = int(math.ceil(max(abs(dx_px), abs(dy_px)) / 2)) + 1
    side = 2 * half + 1
    t = np.linspace(-0.5, 0.5, max(2, int(math.ceil(length * 8)) + 1))
    x, y = half + t * dx_px, half + t * dy_px
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    kernel = np.zeros((side, side), np.float64)
    for dy, dx, w in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)),
                      (1, 0, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (y0 + dy, x0 + dx), w)
    return (kernel / kernel.sum()).astype(np.float32)


class CameraEffects:
    """Applies the camera's effects to rendered frames and decides drops and stamp errors.

    Args:
        config: the scenario's camera section.
        width_px, height_px: the image size.
        seed: an int or :class:`numpy.random.SeedSequence`.
    """

    def __init__(self, config: CameraConfig, width_px: int, height_px: int,
                 seed: int | np.random.SeedSequence) -> None:
        self.config = config
        self._rng = np.random.default_rng(seed)
        c = config
        self.noisy = c.read_noise > 0 or c.full_well > 0
        self.photometric = (self.noisy or c.illumination != 1.0 or c.gain != 1.0
                            or c.gamma != 1.0 or c.illumination_variation > 0)
        self._h = height_px
        self._bank = (self._rng.standard_normal((2 * height_px, width_px, 3), dtype=np.float32)
                      if self.noisy else None)
        shape = (height_px, width_px, 3) if self.photometric else (1, 1, 3)
        self._f = np.empty(shape, np.float32)  # float work buffers only when they are used
        self._g = np.empty(shape, np.float32)
        self._out = np.empty((height_px, width_px, 3), np.uint8)
        if c.gamma != 1.0:
            self._lut = np.clip(255.0 * (np.arange(256) / 255.0) ** (1.0 / c.gamma) + 0.5, 0,
                                255).astype(np.uint8)
        else:
            self._lut = None

    def illumination(self, t_s: float) -> float:
        """Scene light relative to nominal at ``t_s``."""
        c = self.config
        return c.illumination * (1.0 + c.illumination_variation
                                 * math.sin(2.0 * math.pi * t_s / c.illumination_period_s))

    def dropped(self) -> bool:
        """Whether the next frame is lost (draw once per frame)."""
        p = self.config.drop_probability
        return p > 0 and float(self._rng.random()) < p

    def stamp_error_ns(self) -> int:
        """The next frame's stamp error [ns] (normal, bounded to +-3 sigma)."""
        sigma = self.config.stamp_jitter_s
        if sigma <= 0:
            return 0
        e = min(max(float(self._rng.standard_normal()), -3.0), 3.0) * sigma
        return int(round(e * 1e9))

    def apply(self, image: np.ndarray, t_s: float, blur_px: tuple[float, float] = (0.0, 0.0)
              ) -> np.ndarray:
        """The camera's image of the rendered ``image`` (BGR uint8) at ``t_s``.

        Returns ``image`` itself when no effect applies, else this object's own buffer.
        """
        out = image
        if math.hypot(*blur_px) >= MIN_BLUR_PX and self.config.exposure_s > 0:
            cv2.filter2D(image, -1, line_kernel(*blur_px), dst=self._out,
                         borderType=cv2.BORDER_REPLICATE)
            out = self._out
        if not self.photometric:
            return out
        c, f, g = self.config, self._f, self._g
        # Per grey level i: D = gain (S + sigma n), S = light i, sigma^2 = S 255 / full_well
        # + read^2 (two 256-entry tables, then whole-image operations only).
        signal = c.gain * self.illumination(t_s) * np.arange(256, dtype=np.float64)
        cv2.LUT(out, signal.astype(np.float32), dst=f)
        if self.noisy:
            shot = 255.0 / c.full_well if c.full_well > 0 else 0.0
            sigma = c.gain * np.sqrt(signal / c.gain * shot + c.read_noise ** 2)
            cv2.LUT(out, sigma.astype(np.float32), dst=g)
            row = int(self._rng.integers(0, self._h))
            cv2.multiply(g, self._bank[row:row + self._h], dst=g)
            if self._rng.random() < 0.5:
                cv2.subtract(f, g, dst=f)
            else:
                cv2.add(f, g, dst=f)
        cv2.threshold(f, 0.0, 0.0, cv2.THRESH_TOZERO, dst=f)  # negative -> 0 (abs below)
        cv2.convertScaleAbs(f, dst=self._out)  # round, saturate at 255
        if self._lut is not None:
            cv2.LUT(self._out, self._lut, dst=self._out)
        return self._out
