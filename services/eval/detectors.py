"""The detectors an evaluation runs: every detector backend, and the original system's baseline.

Backends come from :mod:`services.detector.backends` (``BACKEND_NAMES``, ``make_backend``),
each driven through its one interface, ``detect(image, prior) -> Detection`` and ``reset()``.

The baseline re-creates the original system's per-frame approach with OpenCV directly (so that
changes to the detector cannot change it): full-frame SIFT at OpenCV's defaults
(contrastThreshold 0.04), brute-force L2 k = 2 matching with Lowe's ratio 0.8, plain RANSAC at
3 px, at least 10 inliers, no region of interest, no plausibility checks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from schemas.angles import fold_angle
from services.detector.backends import BACKEND_NAMES, Backend, make_backend
from services.detector.detector import Detection

BASELINE = "baseline"
BASELINE_RATIO = 0.8
BASELINE_RANSAC_PX = 3.0  # [px]
BASELINE_MIN_INLIERS = 10


def backend_factories(template: np.ndarray) -> dict[str, Callable[[], Backend]]:
    """Every backend of :data:`BACKEND_NAMES` by name, each built on demand.

    Args:
        template: the pad image, BGR uint8.

    Returns:
        name -> a function building the backend; it raises ValueError when the backend cannot
        use this pad (e.g. the fiducial backend on a pad without markers).
    """
    return {name: (lambda n=name: make_backend(n, template)) for name in BACKEND_NAMES}


class BaselineDetector:
    """The original system's detector, frame by frame (see the module docstring).

    Args:
        template: the pad image, BGR or gray uint8.

    Raises:
        ValueError: if the template has fewer than 2 SIFT features.
    """

    def __init__(self, template: np.ndarray) -> None:
        gray = template if template.ndim == 2 else cv2.cvtColor(template, cv2.COLOR_BGR2GRAY)
        self._sift = cv2.SIFT_create()  # OpenCV defaults: contrastThreshold 0.04
        self._matcher = cv2.BFMatcher(cv2.NORM_L2)
        keypoints, self._tpl_desc = self._sift.detectAndCompute(gray, None)
        if self._tpl_desc is None or len(keypoints) < 2:
            raise ValueError("the template has too few SIFT features for the baseline")
        self._tpl_pts = cv2.KeyPoint_convert(keypoints).reshape(-1, 2)
        h, w = gray.shape
        # The template's corners as the original code had them: (0,0), (w,0), (w,h), (0,h).
        self._corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32).reshape(-1, 1, 2)

    def detect(self, image: np.ndarray, prior: Any = None) -> Detection:
        """Detect on the full frame (``prior`` is ignored: the original had no ROI)."""
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        keypoints, desc = self._sift.detectAndCompute(gray, None)
        if desc is None or len(keypoints) < 2:
            return Detection(False, "no features")
        pairs = self._matcher.knnMatch(self._tpl_desc, desc, k=2)
        good = [(p[0].queryIdx, p[0].trainIdx) for p in pairs
                if len(p) == 2 and p[0].distance < BASELINE_RATIO * p[1].distance]
        if len(good) < BASELINE_MIN_INLIERS:
            return Detection(False, f"{len(good)} matches", matches=len(good))
        idx = np.array(good)
        scene_pts = cv2.KeyPoint_convert(keypoints).reshape(-1, 2)
        H, mask = cv2.findHomography(self._tpl_pts[idx[:, 0]], scene_pts[idx[:, 1]],  # noqa: N806
                                     cv2.RANSAC, BASELINE_RANSAC_PX)
        inliers = 0 if mask is None else int(np.count_nonzero(mask))
        if H is None or inliers < BASELINE_MIN_INLIERS:
            return Detection(False, f"{inliers} inliers", matches=len(good), inliers=inliers)
        corners = cv2.perspectiveTransform(self._corners, H).reshape(4, 2).astype(np.float64)
        tl, tr, br, bl = corners
        centroid = corners.mean(axis=0)  # the original took the mean of the four corners
        d = (tr - tl) + (br - bl)
        theta = float(np.arctan2(d[1], d[0]))
        return Detection(
            True, "", matches=len(good), inliers=inliers, homography=H, corners_px=corners,
            centroid_px=centroid,
            width_px=0.5 * float(np.linalg.norm(tr - tl) + np.linalg.norm(br - bl)),
            height_px=0.5 * float(np.linalg.norm(bl - tl) + np.linalg.norm(br - tr)),
            theta_rad=float(fold_angle(theta)))

    def reset(self) -> None:
        """Nothing to forget."""
        return None
