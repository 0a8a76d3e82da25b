"""The pad detector's core: features -> RANSAC homography -> observation (paper III-A, III-B).

Pure: takes images as arrays, returns a :class:`Detection`; no bus, no settings, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from services.detector.features import (
    DEFAULT_TEMPLATE_SCALES,
    SIFT_CONTRAST_THRESHOLD,
    FeatureMatcher,
)
from services.detector.geometry import (
    PlausibilityLimits,
    SearchRegion,
    observation_from_corners,
    plausibility,
    project,
    template_points,
)

MIN_HOMOGRAPHY_MATCHES = 4  # a homography needs at least four correspondences (the paper)
# Robust estimators for cv2.findHomography. MAGSAC++ (OpenCV's USAC) is the default: on a
# 640x480 frame without the pad, plain RANSAC ran its full 2000 iterations on ~30 ORB matches
# (42 ms, as long as the feature extraction) where MAGSAC++ stopped in 0.6 ms; with the pad both
# take < 1 ms and agree on the inliers.
ROBUST_METHODS = {"magsac": cv2.USAC_MAGSAC, "ransac": cv2.RANSAC}


@dataclass(frozen=True)
class DetectorParams:
    """Parameters of :class:`PadDetector`.

    Attributes:
        method: feature method, "sift" or "orb".
        ratio: Lowe ratio of the kNN (k = 2) match test.
        min_matches: fewest ratio-test matches to attempt a homography (at least 4 is used).
        min_inliers: fewest RANSAC inliers for a valid detection.
        ransac_reproj_px: RANSAC reprojection threshold [px].
        sift_contrast_threshold: SIFT's minimum keypoint contrast (see features.py).
        robust_method: "magsac" (MAGSAC++, default) or "ransac" (the paper's plain RANSAC).
        max_features: most features per image (0: unlimited for SIFT, 1500 for ORB).
        norm: SIFT descriptor distance, "l2" or "l1" (the paper's Manhattan distance, V-A).
        matcher: "bf" (brute force) or "flann".
        template_max_side_px: the template is downscaled to at most this side before its
            features are computed (memory and time; a bigger template adds no keypoints that a
            640x480 camera can see).
        limits: plausibility limits on the projected template quad.
    """

    method: str = "sift"
    ratio: float = 0.75
    min_matches: int = 8
    min_inliers: int = 8
    ransac_reproj_px: float = 4.0
    robust_method: str = "magsac"
    max_features: int = 0
    sift_contrast_threshold: float = SIFT_CONTRAST_THRESHOLD
    norm: str = "l2"
    matcher: str = "bf"
    template_max_side_px: int = 640
    limits: PlausibilityLimits = field(default_factory=PlausibilityLimits)


@dataclass
class Detection:
    """The detector's result for one image.

    When ``valid`` is False, ``reason`` says why and every geometric field is None (``matches``
    and ``inliers`` still count what was found). Angles [rad], positions and sizes [px].

    Attributes:
        valid: whether the pad was found.
        reason: "" when valid, else a short explanation.
        matches: ratio-test matches.
        inliers: RANSAC inliers (0 if no homography was estimated).
        homography: template -> image, shape (3, 3), or None.
        corners_px: template TL, TR, BR, BL in the image, shape (4, 2), or None.
        centroid_px: projected template centre, shape (2,), or None.
        width_px: O_w, mean length of the template's top and bottom edges, or None.
        height_px: O_h, mean length of the template's left and right edges, or None.
        theta_rad: orientation folded into [-pi/4, pi/4), or None.
        backend: name of the backend (and its stage) that produced it, e.g. "auto/direct".
        score: the backend's verification score when it has one (ECC correlation, NCC), or None.
        search_region_px: (x0, y0, x1, y1) of the image region searched last, or None (full
            frame).
    """

    valid: bool
    reason: str = ""
    matches: int = 0
    inliers: int = 0
    homography: np.ndarray | None = None
    corners_px: np.ndarray | None = None
    centroid_px: np.ndarray | None = None
    width_px: float | None = None
    height_px: float | None = None
    theta_rad: float | None = None
    backend: str = ""
    score: float | None = None
    search_region_px: tuple[int, int, int, int] | None = None

    def z(self) -> np.ndarray:
        """The observation Z = [x_c, y_c, O_w, O_h, theta], shape (5,).

        Raises:
            ValueError: if the detection is not valid.
        """
        if not self.valid or self.centroid_px is None:
            raise ValueError(f"an invalid detection has no Z ({self.reason})")
        return np.array(
            [self.centroid_px[0], self.centroid_px[1], self.width_px, self.height_px,
             self.theta_rad],
            dtype=np.float64,
        )


class PadDetector:
    """Finds the template pad in images.

    Args:
        template_image: the pad, uint8 gray (h, w) or BGR (h, w, 3).
        params: detector parameters.

    Raises:
        ValueError: on bad parameters or a template without features (see FeatureMatcher).
    """

    def __init__(self, template_image: np.ndarray, params: DetectorParams | None = None) -> None:
        self.params = params or DetectorParams()
        if self.params.robust_method not in ROBUST_METHODS:
            raise ValueError(
                f"unknown robust_method {self.params.robust_method!r}; "
                f"expected one of {tuple(ROBUST_METHODS)}"
            )
        self._robust_flag = ROBUST_METHODS[self.params.robust_method]
        if self.params.method not in DEFAULT_TEMPLATE_SCALES:
            raise ValueError(f"unknown feature method {self.params.method!r}; expected one of "
                             f"{tuple(DEFAULT_TEMPLATE_SCALES)}")
        gray = to_gray(template_image)
        self.template_size_px: tuple[int, int] = (int(gray.shape[1]), int(gray.shape[0]))
        self._template_pts = template_points(*self.template_size_px)
        # Features of a downscaled copy, positions in full-template px (FeatureMatcher scales).
        k0 = min(1.0, self.params.template_max_side_px / max(gray.shape))
        self._matcher = FeatureMatcher(
            gray, self.params.method, self.params.ratio, self.params.max_features,
            template_scales=tuple(k0 * k for k in DEFAULT_TEMPLATE_SCALES[self.params.method]),
            contrast_threshold=self.params.sift_contrast_threshold,
            norm=self.params.norm, matcher=self.params.matcher,
        )
        self._min_matches = max(MIN_HOMOGRAPHY_MATCHES, self.params.min_matches)

    def detect(self, image: np.ndarray, region: SearchRegion | None = None) -> Detection:
        """Detect the pad in one image.

        Args:
            image: uint8 gray (H, W) or BGR (H, W, 3); not modified.
            region: search only this region of the image, at its scale (None: the full frame
                at full resolution). The result is in full-image px either way.

        Returns:
            The detection; ``valid`` False with a reason when the pad is not found or the
            homography is implausible.

        Raises:
            ValueError: if ``image`` is not uint8 HxW or HxWx3.
        """
        gray = to_gray(image)
        tpl_pts, scene_pts = self._matcher.match(work_image(gray, region))
        if region is not None:
            scene_pts = region.points_to_image(scene_pts).astype(np.float32)
        n = int(tpl_pts.shape[0])
        if n < self._min_matches:
            return Detection(False, f"only {n} matches (need {self._min_matches})", matches=n)
        H, mask = cv2.findHomography(  # noqa: N806 (the paper's H)
            tpl_pts, scene_pts, self._robust_flag, self.params.ransac_reproj_px
        )
        if H is None:
            return Detection(False, f"homography: none found from {n} matches", matches=n)
        inliers = int(np.count_nonzero(mask))
        if inliers < self.params.min_inliers:
            return Detection(
                False, f"{inliers} inliers of {n} (need {self.params.min_inliers})",
                matches=n, inliers=inliers,
            )
        pts = project(H, self._template_pts)
        corners, centre = pts[:4], pts[4]
        why = plausibility(corners, gray.shape[1], gray.shape[0], self.params.limits)
        if why:
            return Detection(False, f"homography: {why}", matches=n, inliers=inliers)
        centroid, width_px, height_px, theta_rad = observation_from_corners(corners, centre)
        return Detection(
            True, "", matches=n, inliers=inliers, homography=H, corners_px=corners,
            centroid_px=centroid, width_px=width_px, height_px=height_px, theta_rad=theta_rad,
        )


def work_image(gray: np.ndarray, region: SearchRegion | None) -> np.ndarray:
    """The pixels of ``region``: a view of ``gray`` at scale 1, one INTER_AREA resize below."""
    if region is None:
        return gray
    crop = gray[region.y0_px:region.y1_px, region.x0_px:region.x1_px]
    if region.scale >= 1.0:
        return crop
    # dsize from fx, fy: OpenCV then maps pixel centres with exactly this scale.
    return cv2.resize(crop, None, fx=region.scale, fy=region.scale, interpolation=cv2.INTER_AREA)


def to_gray(image: np.ndarray) -> np.ndarray:
    """The image as uint8 HxW: a view if already gray, one cvtColor if BGR."""
    if image.dtype != np.uint8 or not (
        image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)
    ):
        raise ValueError(f"expected a uint8 HxW or HxWx3 image, got {image.dtype} {image.shape}")
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
