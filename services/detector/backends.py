"""Detector backends behind the one :class:`~.detector.Detection` (pure core, no I/O).

Every backend has a ``name``, ``detect(image, prior=None, sides_px=None) -> Detection`` and
``reset()``; build one with :func:`make_backend`. The tracker's prediction for the frame, when
there is one, comes in as a :class:`Prior`; the pad sides the vehicle's height allows, when it is
known, as ``sides_px`` (:func:`expected_sides_px`): a detection outside them is invalid, and the
global search looks for no other sizes. Backends may keep temporal state (the last good
homography), which ``reset()`` forgets.

- ``feature``: SIFT / ORB keypoints, ratio test, RANSAC / MAGSAC++ (:class:`.PadDetector`); with
  a prior it searches a region of interest around the predicted pad, downscaled when the pad
  is large.
- ``direct``: keypoint-free, intensity-based homography refinement (OpenCV's ECC,
  ``findTransformECC`` with ``MOTION_HOMOGRAPHY``, coarse to fine), initialised from its last
  homography or the prior's; validated by the ECC correlation and the quad's plausibility.
- ``global``: (re)acquisition without keypoints: a rotation-invariant (radially averaged)
  template matched by normalised cross-correlation at several scales on a downsampled frame,
  the rotation found by circular correlation of polar images against the template over a full
  turn, then ECC; a candidate is only reported when its ECC correlation passes a threshold
  measured on pad-free renders.
- ``fiducial``: ArUco / AprilTag markers (``cv2.aruco``) found once in the template; the
  homography from the detected markers' corners mapped to their template positions.
- ``auto``: fiducial (if the template has markers) or global acquisition, then ``direct``
  tracking in a region around the last pose moved by the tracker's prediction; after a miss it
  searches around the prior, then the full frame.
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

import cv2
import numpy as np

from schemas.angles import fold_angle
from services.detector.detector import (
    Detection,
    DetectorParams,
    PadDetector,
    to_gray,
    work_image,
)
from services.detector.geometry import (
    SearchRegion,
    observation_from_corners,
    plausibility,
    project,
    template_points,
)

BACKEND_NAMES = ("feature", "direct", "global", "fiducial", "auto")


@dataclass(frozen=True)
class Prior:
    """What the tracker predicts for this frame.

    Attributes:
        centroid_px: predicted pad centre (x, y) [px].
        width_px: predicted O_w [px].
        height_px: predicted O_h [px].
        theta_rad: predicted orientation, folded into [-pi/4, pi/4) [rad].
        homography: the last good template -> image homography, shape (3, 3), or None.
    """

    centroid_px: tuple[float, float]
    width_px: float
    height_px: float
    theta_rad: float
    homography: np.ndarray | None = None


Sides = tuple[float, float]  # [px] (smallest, largest) side sqrt(O_w O_h) a detection may have


def expected_sides_px(distance_m: float, fx_px: float, fy_px: float, pad_size_m: float,
                      band: tuple[float, float]) -> Sides:
    """The pad sides [px] a detection may have when the camera is ``distance_m`` above the pad.

    A pinhole camera looking straight down at a plane ``distance_m`` away sees a square of side
    ``pad_size_m`` as ``sqrt(fx fy) pad_size_m / distance_m`` px anywhere in the image; tilt,
    lens distortion, a rangefinder read along a tilted axis or ending on the ground beside a
    raised pad change that by factors that ``band`` (low, high) must cover.
    """
    side = math.sqrt(fx_px * fy_px) * pad_size_m / distance_m
    return (band[0] * side, band[1] * side)


def within_sides(det: Detection, sides_px: Sides | None) -> Detection:
    """``det``, or an invalid detection if its side lies outside ``sides_px`` (None: any)."""
    if sides_px is None or not det.valid:
        return det
    side = math.sqrt(float(det.width_px) * float(det.height_px))  # type: ignore[arg-type]
    if sides_px[0] <= side <= sides_px[1]:
        return det
    return Detection(False, f"pad side {side:.0f} px outside the {sides_px[0]:.0f}-"
                     f"{sides_px[1]:.0f} px the height allows", matches=det.matches,
                     inliers=det.inliers, backend=det.backend, score=det.score,
                     search_region_px=det.search_region_px)


def _both(a: Sides | None, b: Sides | None) -> Sides | None:
    """Sides within both bands (None: no bound); may be empty (low > high)."""
    if a is None or b is None:
        return a if b is None else b
    return (max(a[0], b[0]), min(a[1], b[1]))


@dataclass(frozen=True)
class BackendParams:
    """Parameters of every backend (each uses its own).

    Attributes:
        feature: the feature backend's parameters (its ``limits`` apply to every backend).
        roi_margin_frac: region of interest margin on each side, fraction of the pad's size.
        roi_min_side_px: smallest region of interest side [px].
        track_pad_px: a region is downscaled so that the pad spans at most this [px] (its
            bounding box). 120 against 160: ECC tracking takes about half the time below 1.5 m
            (0.6 m: 3.1-5.2 against 6.9-9.4 ms a frame, 3 pads) for centroid errors within
            0.03 px at 0.6-2 m (0.19-0.21 against 0.07-0.12 px at 0.4 m). A track's region
            clipped by the image's edge (the pad reaching past it) is downscaled less, to at
            most the area of an unclipped one (side ``(1 + 2 roi_margin_frac) track_pad_px``)
            and the pad at most 1.3 times the largest template level: near the ground only
            part of the pad is in view, and at 120 px for the whole pad the part in view kept
            too little detail (the screenshot pad was lost at 0.36 m, its view 128 x 96 work
            px; tracked to 0.32 m with it).
        track_coarsest_pad_px: a track's ECC halves the work image only while the pad
            spans at least this [px] at the coarsest level (an acquisition's goes down to
            ``2 * EccAligner.MIN_LEVEL_PX``, 24 px). A track starts within a few px of its
            pose; at the 24-30 px level the outline of a pad that reaches past the image's
            edge is a few blurred pixels, and ECC left the true pose from there for a wrong
            optimum (measured on a screenshot pad's landing frames at 0.5-0.44 m, 430-500 px,
            from 0-5 px off its pose: 41-56 px off, correlation 0.89-0.90, in 9 of 32 starts;
            with 40 px, every start 1.3-3.1 px off).
        direct_min_correlation: ECC correlation below which ``direct`` says invalid.
        direct_max_iterations: ECC iterations per pyramid level.
        direct_eps: ECC convergence threshold (change of the warp).
        direct_max_template_px: side of the largest template level ECC uses [px].
        direct_context_frac: width of a ring around the pad that ECC aligns too, as a
            fraction of the template level's side (2 to ``direct_context_max_px`` px), where
            the pad stands out from the ground (see ``direct_context_min_contrast``); 0
            disables. The ring has the ground's grey: the pad's outline becomes part of the
            template, and ECC's correlation (the thresholds' ``rho``) is then that of pad and
            ring. Measured on a screenshot pad (a white page with fine text, 50 px at 4 m):
            without it, ECC from 1.4-4 px / 4-12 % / 1.6-5 deg off the true pose ended a median
            18-19 px off (it fitted the inner window: the text is a blur at that size) and
            the global search's ECC failed or made up quads 0.5-0.65 of the pad's size; with
            the ring 0.35 px, and its acquisitions' centres within 2.1 px but one of 11
            (8.2). Fiducial pad 0.77 -> 0.61 px; default, paper pad and photo unchanged
            (they have no ring, below).
        direct_context_max_px: the ring's largest width [template level px]. A wide ring
            outweighs the pad's inner detail where that must hold the pose: at 0.5 m, the
            screenshot pad's bottom edge out of view, a 0.15 ring (19 px at the 128 px level)
            ended 15-32 px off, 4 px 1.4-6.5 px.
        direct_context_min_contrast: the ring is used only where the pad's median grey (at the
            start pose) differs from the ground's grey by this many of the ground's robust
            standard deviations (1.4826 MAD). The ground's grey is the farther from the pad's
            of two estimates: the ring's own median (right for a track's start, even close to
            the ground where the pad fills the region) and the region's (right for an
            acquisition's start, however far off). Median at the true pose (landing frames at
            2-4 m; region estimate): paper pad 0.37, photo 0.47, default 1.0 (no ring for
            these; with one, the paper pad's error grew from 0.6 to 0.8-1.5 px), fiducial 5.0,
            the screenshot 6.6.
        global_frame_width_px: width the frame is downscaled to for global matching [px].
        global_min_pad_px: smallest pad side searched, in downscaled px.
        global_scale_step: ratio of consecutive template sizes.
        global_candidates: best NCC peaks verified per frame.
        global_blobs: also take places dense in strong edges as candidates (a textured pad
            whose rotation average is flat, see ``GlobalBackend._blobs``).
        global_blob_gradient: a strong edge has this many times the frame's median gradient.
        global_blob_candidates: blobs verified per search (the best by polar NCC), in
            addition to ``global_candidates``.
        global_min_gradient: a frame (or region) whose strongest edge, the largest 3x3 Sobel
            gradient magnitude of the downscaled work image (a sharp step of g grey levels gives
            4 g), is below this holds no pad: it costs no search. Measured: frames where the
            pad was then found had at least 117 (``padland eval vision``, paper pad; default
            157, fiducial 197; landing trials in ideal, default and low-light 435); the smooth
            ground the ``ideal`` camera sees from the ground 11-12, noisy ground 23.
        global_min_polar_ncc: a frame whose best peak's polar NCC (before polishing) is below
            this has no candidate, and costs no polishing and no ECC. Measured before polishing
            on the three pads: pads that were then found scored at least 0.396 (landing
            trials, default, windy and low-light, seeds 1-3) and 0.421 (``padland eval
            vision``, every condition); frames of the vehicle on the ground, where nothing can
            be found, have a median of 0.33, so 65 % of them stop here.
        global_min_correlation: ECC correlation a global candidate needs.
        global_min_score: ECC correlation + polar NCC (:class:`PolarMatcher`) an acquired (or
            small, < 45 px) pad needs. Measured on sim renders of the 3 pads at 4-8.5 m, and
            180 pad-free frames per pad (plain, blurred, dark + noise), 8 candidates each: fits
            of >= 30 px on pad-free ground at most 1.37, true pads at least 1.65.
        global_min_score_tiny: the same below 30 px, where ECC fits texture best: pad-free at
            most 1.60 (default pad), true pads at least 1.65 (paper pad), 1.79 (the others).
        global_calibrate: raise ``global_min_score`` and ``global_min_score_tiny`` for a
            template that fits texture well: to the best score it reaches on pad-free 1/f
            noise (:func:`made_up_scores`) plus ``CALIBRATION_MARGIN``; the tiny threshold
            also over that noise blurred. Measured: a photo reached 1.63 on that noise and 1.65
            on the sim's grass, where it made up a pad in 114 of 500 pad-free frames at the
            fixed thresholds; the project's pads 1.21-1.40.
        fiducial_dictionary: ``cv2.aruco`` dictionary name, e.g. "DICT_APRILTAG_36h11".
        fiducial_ids: marker ids used (empty: every marker found in the template).
        fiducial_refine: refine the markers' homography with ECC over the whole pad (kept
            only if ECC validates it): marker corners of a ~20 px tag are off by 1-2 px, which
            the extrapolation to the pad's corners doubles.
        turn_check_growth: ``auto`` only: each time a track's pad has grown this much since
            it was acquired or last checked, ECC also runs from the other three quarter turns
            of its pose, and takes one whose correlation beats the track's by
            ``turn_check_margin``; 0 disables. Why: a pad with little inner detail at the
            acquisition's size (a screenshot page at 4 m) may be acquired turned by a quarter,
            which its outline cannot tell; near the ground its detail can (at 0.9-0.5 m, the
            screenshot: 0.98 against 0.90-0.91), and the turned track was lost there.
        lost_search_after: ``auto`` only: once this many frames in a row had no pad, it
            acquires only on every ``lost_search_period``-th frame and reports the others
            invalid at no cost. A failed full-frame acquisition costs 35-80 ms (640x480, a
            view filled by the pad after touchdown, or the climb off the pad), longer than a
            camera period: searching every frame then delays every later frame. 0 disables.
        lost_search_period: see ``lost_search_after``; re-acquisition then waits at most
            ``lost_search_period - 1`` frames. A track lost while the pad was larger than the
            frame's shorter side (it overfilled the view: at touchdown, 22 failed searches of
            50-75 ms each in a trial) is throttled at once, after one search: the global
            search looks for pads up to that size, so it can find the pad again only after a
            climb.
        overfill_search_period: the search period after such an overfill loss instead of
            ``lost_search_period`` (10: every 0.5 s at 20 FPS). Those searches cannot succeed
            before a climb of several tenths of a metre (the retry's), and each costs a
            global search (60-150 ms), the lockstep touchdown's largest cost.
    """

    feature: DetectorParams = field(default_factory=DetectorParams)
    roi_margin_frac: float = 0.6
    roi_min_side_px: int = 96
    track_pad_px: float = 120.0
    track_coarsest_pad_px: float = 40.0
    direct_min_correlation: float = 0.8
    direct_max_iterations: int = 40
    direct_eps: float = 1e-3
    direct_max_template_px: int = 128
    direct_context_frac: float = 0.06
    direct_context_max_px: int = 4
    direct_context_min_contrast: float = 2.5
    global_frame_width_px: int = 320
    global_min_pad_px: float = 10.0
    global_scale_step: float = 1.2
    global_candidates: int = 3
    global_blobs: bool = True
    global_blob_gradient: float = 3.0
    global_blob_candidates: int = 2
    global_min_gradient: float = 30.0
    global_min_polar_ncc: float = 0.35
    global_min_correlation: float = 0.8
    global_min_score: float = 1.5
    global_min_score_tiny: float = 1.62
    global_calibrate: bool = True
    fiducial_dictionary: str = "DICT_APRILTAG_36h11"
    fiducial_ids: tuple[int, ...] = ()
    fiducial_refine: bool = True
    turn_check_growth: float = 1.5
    turn_check_margin: float = 0.03
    lost_search_after: int = 10
    lost_search_period: int = 4
    overfill_search_period: int = 10


class Backend(Protocol):
    """A pad detector: one image (and the tracker's prior) in, one detection out."""

    name: str

    def detect(self, image: np.ndarray, prior: Prior | None = None,
               sides_px: Sides | None = None) -> Detection:
        """Detect the pad; ``image`` uint8 gray or BGR, not modified."""
        ...

    def reset(self) -> None:
        """Forget temporal state (e.g. after the track was lost)."""
        ...


def prior_corners(prior: Prior) -> np.ndarray:
    """The prior's pad quad, a rotated rectangle, shape (4, 2) [px].

    The corner order is the template's up to the pad's four-fold symmetry.
    """
    c, s = math.cos(prior.theta_rad), math.sin(prior.theta_rad)
    ex = np.array([c, s]) * 0.5 * prior.width_px
    ey = np.array([-s, c]) * 0.5 * prior.height_px
    ctr = np.asarray(prior.centroid_px, dtype=np.float64)
    return np.array([ctr - ex - ey, ctr + ex - ey, ctr + ex + ey, ctr - ex + ey])


def prior_from_state(x: np.ndarray | list[float], dt_s: float,
                     homography: np.ndarray | None = None) -> Prior:
    """The tracker's state X (eq. 5) moved ``dt_s`` ahead at its rates, as a :class:`Prior`.

    Args:
        x: [x_c, y_c, O_w, O_h, theta, and their rates], shape (10,) [px, rad, px/s, rad/s].
        dt_s: time from the state's stamp to the frame's [s].
        homography: the last good homography, passed through.
    """
    v = np.asarray(x, dtype=np.float64)
    p = v[:5] + v[5:10] * dt_s
    return Prior((float(p[0]), float(p[1])), float(p[2]), float(p[3]),
                 float(fold_angle(p[4])), homography)


def detection_from_homography(H: np.ndarray, template_size_px: tuple[int, int],  # noqa: N803
                              image_w: int, image_h: int, params: BackendParams, backend: str,
                              matches: int = 0, inliers: int = 0,
                              score: float | None = None) -> Detection:
    """A detection from a template -> image homography, invalid if the quad is implausible."""
    pts = project(H, template_points(*template_size_px))
    corners, centre = pts[:4], pts[4]
    why = plausibility(corners, image_w, image_h, params.feature.limits)
    if why:
        return Detection(False, f"homography: {why}", matches=matches, inliers=inliers,
                         backend=backend, score=score)
    centroid, width_px, height_px, theta_rad = observation_from_corners(corners, centre)
    return Detection(True, "", matches=matches, inliers=inliers, homography=H,
                     corners_px=corners, centroid_px=centroid, width_px=width_px,
                     height_px=height_px, theta_rad=theta_rad, backend=backend, score=score)


def _region_tuple(region: SearchRegion | None) -> tuple[int, int, int, int] | None:
    if region is None:
        return None
    return (region.x0_px, region.y0_px, region.x1_px, region.y1_px)


class FeatureBackend:
    """SIFT / ORB (:class:`.PadDetector`), in a region of interest around the prior if given.

    Args:
        template_image: the pad, uint8 gray or BGR.
        params: backend parameters (``params.feature`` for the detector).

    Raises:
        ValueError: on bad parameters or a template without features.
    """

    name = "feature"

    def __init__(self, template_image: np.ndarray, params: BackendParams | None = None) -> None:
        self.params = params or BackendParams()
        self.detector = PadDetector(template_image, self.params.feature)

    def region(self, image_w: int, image_h: int, prior: Prior | None) -> SearchRegion | None:
        """The region searched for ``prior`` (None: the full frame)."""
        if prior is None:
            return None
        pts = (project(prior.homography, template_points(*self.detector.template_size_px))[:4]
               if prior.homography is not None else prior_corners(prior))
        return SearchRegion.around(pts, image_w, image_h, self.params.roi_margin_frac,
                                   self.params.roi_min_side_px,
                                   # SIFT finds the pad from ~60 px: keep it well above that
                                   # (320 px: what it was before track_pad_px went to 120).
                                   max(2.0 * self.params.track_pad_px, 320.0))

    def detect(self, image: np.ndarray, prior: Prior | None = None,
               sides_px: Sides | None = None) -> Detection:
        """Detect the pad, in the region around ``prior`` if given (see :meth:`region`)."""
        gray = to_gray(image)
        region = self.region(gray.shape[1], gray.shape[0], prior)
        det = self.detector.detect(gray, region)
        det.backend = self.name
        det.search_region_px = _region_tuple(region)
        return within_sides(det, sides_px)

    def reset(self) -> None:
        """Nothing to forget: the feature backend has no temporal state."""


def _mapping(scale_x: float, scale_y: float) -> np.ndarray:
    """B, shape (3, 3): fine px = B @ coarse px for a copy resized by (scale_x, scale_y).

    Pixel centres: x_fine + 0.5 = (x_coarse + 0.5) / scale_x.
    """
    return np.array([[1.0 / scale_x, 0.0, 0.5 / scale_x - 0.5],
                     [0.0, 1.0 / scale_y, 0.5 / scale_y - 0.5], [0.0, 0.0, 1.0]])


_HALF = _mapping(0.5, 0.5)  # level l px -> level l-1 px of a halving pyramid
_HALF_INV = np.linalg.inv(_HALF)


def _quarter_turn(template_size_px: tuple[int, int], turns: int) -> np.ndarray:
    """Template px -> template px: ``turns`` quarter turns about the template's centre."""
    w, h = template_size_px
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    c, s = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][turns % 4]
    return np.array([[c, -s, cx - c * cx + s * cy], [s, c, cy - s * cx - c * cy], [0.0, 0.0, 1.0]])


def _shift(px: float) -> np.ndarray:
    """Translation by (-px, -px): a template framed by a ``px`` border -> the bare template."""
    return np.array([[1.0, 0.0, -px], [0.0, 1.0, -px], [0.0, 0.0, 1.0]])


class EccAligner:
    """Intensity-based homography refinement of the template in an image (OpenCV's ECC).

    The template is kept as a small pyramid (largest side ``direct_max_template_px``); the image
    region around the initial quad is cropped (a view) and downscaled so the pad spans at most
    ``track_pad_px``, then ``findTransformECC(MOTION_HOMOGRAPHY)`` runs coarse to fine.

    Args:
        template_gray: the pad, uint8 (h, w).
        params: backend parameters.
    """

    MIN_LEVEL_PX = 12  # [px] coarsest pyramid level's pad side
    GAUSS = 5
    EDGE_MARGIN_PX = 3  # [px of the finest level's image] between the pad's support and the edge

    def __init__(self, template_gray: np.ndarray, params: BackendParams) -> None:
        self.params = params
        h, w = template_gray.shape
        self.template_size_px = (int(w), int(h))
        k = min(1.0, params.direct_max_template_px / max(h, w))
        top = cv2.resize(template_gray, (max(8, round(w * k)), max(8, round(h * k))),
                         interpolation=cv2.INTER_AREA)
        self.levels = [top]
        while min(self.levels[-1].shape) >= 2 * self.MIN_LEVEL_PX:
            lh, lw = self.levels[-1].shape
            self.levels.append(cv2.resize(self.levels[-1], (lw // 2, lh // 2),
                                          interpolation=cv2.INTER_AREA))
        # level px -> full template px, per level (halvings are exact only for even sides)
        self._to_template = [
            _mapping(lvl.shape[1] / w, lvl.shape[0] / h) for lvl in self.levels]
        self._masks: dict[tuple[int, int, int], np.ndarray] = {}
        self._criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
                          params.direct_max_iterations, params.direct_eps)

    def refine(self, gray: np.ndarray, H0: np.ndarray,  # noqa: N803 (paper's H)
               partial_support: bool = False, ring: bool = True,
               ) -> tuple[np.ndarray | None, float, str, SearchRegion | None, bool]:
        """Align the template to ``gray`` starting from ``H0`` (template -> image).

        With ``partial_support`` (a track's), a pad that ``H0`` puts partly outside the image is
        aligned on the template pixels it puts inside (see the loop below), a region the
        image's edge clips is worked finer (``track_pad_px``), and the pyramid stops at
        ``track_coarsest_pad_px``; else the whole template, down to 24 px.

        With ``ring`` false, no ring of ground frames the template, whatever the contrast.

        Returns:
            (H or None, ECC correlation (0 if it failed), reason when it failed, region used,
            whether a ring framed the template).
        """
        ih, iw = gray.shape
        corners = project(H0, template_points(*self.template_size_px))[:4]
        m = self.EDGE_MARGIN_PX
        partial = partial_support and bool(np.any(corners < m) or np.any(corners[:, 0] > iw - 1 - m)
                       or np.any(corners[:, 1] > ih - 1 - m))
        region = SearchRegion.around(corners, iw, ih, self.params.roi_margin_frac, 32,
                                     self.params.track_pad_px)
        if region is None:
            return None, 0.0, "prior quad outside the image", None, False
        if partial_support:
            region = self._unclip(region, iw, ih)
        work = work_image(gray, region)
        side_work_px = math.sqrt(max(_quad_area(corners), 1.0)) * region.scale
        # The finest template level at most 1.3x the pad's size in the work image: a template
        # much finer than the image would compare sharp edges with blurred ones (measured: ECC
        # correlation 0.77 instead of 0.90 on a blurred 31 px pad with the 64 px level).
        top = 0
        while top + 1 < len(self.levels) and self.levels[top].shape[1] > 1.3 * side_work_px:
            top += 1
        H = np.linalg.inv(region.to_image()) @ H0 @ self._to_template[top]  # noqa: N806
        # Coarse to fine: the image halved as often as the template levels below ``top`` allow.
        coarsest_px = (self.params.track_coarsest_pad_px if partial_support
                       else 2 * self.MIN_LEVEL_PX)
        n_coarse = 0
        while (top + n_coarse + 1 < len(self.levels)
               and side_work_px / 2 ** (n_coarse + 1) >= coarsest_px):
            n_coarse += 1
        images = [work]
        for _ in range(n_coarse):
            images.append(cv2.pyrDown(images[-1]))
        rho = 0.0
        ground = self._ground_level(work, H, self.levels[top]) if ring else None
        for _ in range(n_coarse):
            H = _HALF_INV @ H @ _HALF  # noqa: N806
        for c in range(n_coarse, -1, -1):
            img = images[c]
            if min(img.shape) < 8:
                return None, 0.0, "region too small", region, ground is not None
            level = self.levels[top + c]
            ring = 0 if ground is None else self._ring_px(level)
            if ring:
                # The template in a ring of the ground's grey: ECC aligns the pad's outline too.
                level = cv2.copyMakeBorder(level, ring, ring, ring, ring, cv2.BORDER_CONSTANT,
                                           value=ground)
                H = H @ _shift(ring)  # noqa: N806 (ringed template px -> level px -> image)
            warp = (H / H[2, 2]).astype(np.float32)
            try:
                if partial:
                    # Part of the pad lies outside the image: ECC compares only the template's
                    # pixels that the start puts inside it (EDGE_MARGIN_PX in), a fixed support.
                    # Measured: a pad larger than the frame (500 px) failed to converge from 3 px
                    # off its true pose, and aligned within 2.2 px (correlation 0.997) this way.
                    inside = cv2.warpPerspective(self._inner_mask(img.shape, c), warp,
                                                 (level.shape[1], level.shape[0]),
                                                 flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
                    if cv2.countNonZero(inside) < 16:  # the result's visible fraction is checked
                        return None, 0.0, "the pad is not in the image", region, ground is not None
                    rho, warp = cv2.findTransformECCWithMask(
                        level, img, inside, None, warp, cv2.MOTION_HOMOGRAPHY, self._criteria,
                        self.GAUSS)
                else:
                    rho, warp = cv2.findTransformECC(level, img, warp, cv2.MOTION_HOMOGRAPHY,
                                                     self._criteria, None, self.GAUSS)
            except cv2.error:
                return None, 0.0, "ECC did not converge", region, ground is not None
            H = warp.astype(np.float64)  # noqa: N806
            if ring:
                H = H @ _shift(-ring)  # noqa: N806
            if c:
                H = _HALF @ H @ _HALF_INV  # noqa: N806
        H_img = region.to_image() @ H @ np.linalg.inv(self._to_template[top])  # noqa: N806
        return H_img, float(rho), "", region, ground is not None

    def _unclip(self, region: SearchRegion, image_w: int, image_h: int) -> SearchRegion:
        """``region`` at a finer scale if the image's edge clipped it (see ``track_pad_px``).

        The finer scale keeps the work image within the area of an unclipped region, and the
        pad within 1.3 times the largest template level (as the level choice in
        :meth:`refine`: an image much finer than the template only lowers the correlation;
        measured with no such bound, the screenshot's fell from 0.97 to 0.87 by 0.36 m and it
        was lost there).
        """
        clipped = (region.x0_px == 0 or region.y0_px == 0 or region.x1_px == image_w
                   or region.y1_px == image_h)
        if region.scale >= 1.0 or not clipped:
            return region
        area_px = (region.x1_px - region.x0_px) * (region.y1_px - region.y0_px)
        unclipped_px = ((1.0 + 2.0 * self.params.roi_margin_frac) * self.params.track_pad_px) ** 2
        side_px = self.params.track_pad_px / region.scale  # the pad's box, image px
        scale = min(1.0, math.sqrt(unclipped_px / max(area_px, 1)),
                    1.3 * max(self.levels[0].shape) / side_px)
        return region if scale <= region.scale else replace(region, scale=scale)

    def _ring_px(self, level: np.ndarray) -> int:
        """The context ring's width at this template level [px]: 2 to ``direct_context_max_px``."""
        return max(2, min(math.ceil(self.params.direct_context_frac * max(level.shape)),
                          self.params.direct_context_max_px))

    def _ground_level(self, work: np.ndarray, H: np.ndarray,  # noqa: N803
                      level: np.ndarray) -> float | None:
        """The ground's grey around the pad at ``H`` (level px -> ``work`` px), or None.

        Two estimates of the ground's grey, each a median with a robust spread (1.4826 MAD):

        - the ring itself around the start quad: right when the start is (a track's), even
          where the pad is most of the region (close to the ground);
        - the whole work region (the start quad with ``roi_margin_frac`` of its side on each
          side): right however far off the start is (an acquisition's may be a fraction of
          the pad, inside it) while the pad is a minority of the region.

        The one farther from the pad's median grey at ``H`` is taken. None (no ring) when the
        ring is disabled or the pad does not stand out from it by
        ``direct_context_min_contrast`` of its spread: a pad about the ground's grey has no
        outline to align, and the ring would add the ground's texture as noise (see
        :class:`BackendParams`).
        """
        if self.params.direct_context_frac <= 0:
            return None
        ring = self._ring_px(level)
        lh, lw = level.shape
        size = (lw + 2 * ring, lh + 2 * ring)
        warp = (H @ _shift(ring)).astype(np.float32)
        seen = cv2.warpPerspective(work, warp, size,
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
        on_pad = np.zeros(seen.shape, bool)
        on_pad[ring:ring + lh, ring:ring + lw] = True
        box = project(warp.astype(np.float64), np.array(
            [[0.0, 0.0], [size[0], 0.0], [size[0], size[1]], [0.0, size[1]]]))
        if np.all(box >= 0) and np.all(box[:, 0] <= work.shape[1] - 1) and np.all(
                box[:, 1] <= work.shape[0] - 1):
            inside = np.ones(seen.shape, bool)  # all of it in the image (most frames)
        else:
            inside = cv2.warpPerspective(np.full(work.shape, 255, np.uint8), warp, size,
                                         flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
        pad = seen[on_pad & inside]
        if pad.size < lw * lh // 4:
            return None
        pad_px = float(np.median(pad))
        around = seen[~on_pad & inside]
        best: tuple[float, float] | None = None  # (contrast in sigmas, ground grey)
        region = work[::2, ::2]  # a median needs no more
        for ground in ((around,) if around.size >= 2 * (lw + lh) else ()) + (region,):
            grey = float(np.median(ground))
            sigma = 1.4826 * float(np.median(np.abs(ground.astype(np.float32) - grey)))
            contrast = abs(pad_px - grey) / max(1.0, sigma)
            if best is None or contrast > best[0]:
                best = (contrast, grey)
        assert best is not None
        return best[1] if best[0] >= self.params.direct_context_min_contrast else None

    def _inner_mask(self, shape: tuple[int, ...], halvings: int) -> np.ndarray:
        """255 on an image of ``shape`` but for a rim: EDGE_MARGIN_PX at the finest level.

        At least 1 px at this one, ``halvings`` times halved; one mask per shape and level.
        """
        key = (*shape[:2], halvings)
        mask = self._masks.get(key)
        if mask is None:
            mask = np.zeros(shape[:2], np.uint8)
            m = max(1, math.ceil(self.EDGE_MARGIN_PX / 2 ** halvings))
            mask[m:-m, m:-m] = 255
            self._masks[key] = mask
        return mask


MIN_VISIBLE_FRACTION = 0.3  # ECC results need this much of the pad inside the image
MAX_ACQUIRED_ASPECT = 1.5  # O_w / O_h either way an acquired pad may have (DirectBackend)
SMALL_PAD_PX = 45.0  # [px] below this side, tracked ECC results are verified like acquired ones
TINY_PAD_PX = 30.0  # [px] below this side, global_min_score_tiny applies
_GRID = (np.stack(np.meshgrid(np.linspace(0.05, 0.95, 10), np.linspace(0.05, 0.95, 10)),
                  axis=-1).reshape(-1, 2))


def visible_fraction(H: np.ndarray, template_size_px: tuple[int, int],  # noqa: N803
                     image_w: int, image_h: int) -> float:
    """Fraction of the pad (a 10x10 grid over the template) that ``H`` maps into the image."""
    w, h = template_size_px
    pts = project(H, _GRID * (w, h) - 0.5)
    inside = ((pts[:, 0] >= -0.5) & (pts[:, 0] <= image_w - 0.5)
              & (pts[:, 1] >= -0.5) & (pts[:, 1] <= image_h - 0.5))
    return float(np.count_nonzero(inside)) / len(pts)


def _subpixel_peak(res: np.ndarray, px: int, py: int) -> tuple[float, float]:
    """The peak of a correlation map refined by a parabola through its neighbours."""

    def offset(a: float, b: float, c: float) -> float:
        d = a - 2.0 * b + c
        return 0.0 if d >= 0.0 else float(np.clip(0.5 * (a - c) / d, -0.5, 0.5))

    h, w = res.shape
    fx = px + (offset(res[py, px - 1], res[py, px], res[py, px + 1]) if 0 < px < w - 1 else 0.0)
    fy = py + (offset(res[py - 1, px], res[py, px], res[py + 1, px]) if 0 < py < h - 1 else 0.0)
    return float(fx), float(fy)


def _max_gradient(img: np.ndarray) -> float:
    """The largest 3x3 Sobel gradient magnitude of a float32 image (4 g at a sharp step of g)."""
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1)
    return math.sqrt(float((gx * gx + gy * gy).max()))


def _quad_area(c: np.ndarray) -> float:
    """Shoelace area of a quad, shape (4, 2) [px^2] (absolute)."""
    return 0.5 * abs(float(np.sum(c[:, 0] * np.roll(c[:, 1], -1)
                                  - c[:, 1] * np.roll(c[:, 0], -1))))


def _similarity(template_size_px: tuple[int, int], centre_px: tuple[float, float],
                side_px: float, angle_rad: float, aspect: float = 1.0) -> np.ndarray:
    """Template -> image: centred at ``centre_px``, turned by ``angle_rad`` (x towards y).

    The template's width is scaled to ``side_px``, its height by ``1 / aspect`` as much.
    """
    w, h = template_size_px
    s = side_px / w
    c, si = math.cos(angle_rad), math.sin(angle_rad)
    to_centre = np.array([[1.0, 0.0, -(w - 1) / 2.0], [0.0, 1.0, -(h - 1) / 2.0], [0, 0, 1.0]])
    rot = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
    scale = np.diag([s, s / aspect, 1.0])
    place = np.array([[1.0, 0.0, centre_px[0]], [0.0, 1.0, centre_px[1]], [0.0, 0.0, 1.0]])
    return place @ rot @ scale @ to_centre


def homography_from_prior(prior: Prior, template_size_px: tuple[int, int],
                          quarter_turns: int = 0) -> np.ndarray:
    """A template -> image homography matching the prior's quad.

    Turned by ``quarter_turns`` quarter turns: the prior's theta is folded, the pad's
    orientation is one of four.
    """
    return _similarity(template_size_px, prior.centroid_px, prior.width_px,
                       prior.theta_rad + quarter_turns * math.pi / 2,
                       aspect=prior.width_px / max(prior.height_px, 1e-6))


def moved_by_prior(H: np.ndarray, template_size_px: tuple[int, int],  # noqa: N803
                   prior: Prior) -> np.ndarray:
    """``H`` moved (similarity about its centre) so its observation matches the prior's."""
    pts = project(H, template_points(*template_size_px))
    centroid, w_px, h_px, theta = observation_from_corners(pts[:4], pts[4])
    k = math.sqrt(max(prior.width_px * prior.height_px, 1e-6) / max(w_px * h_px, 1e-6))
    a = float(fold_angle(prior.theta_rad - theta))
    c, s = math.cos(a) * k, math.sin(a) * k
    to_origin = np.array([[1.0, 0.0, -centroid[0]], [0.0, 1.0, -centroid[1]], [0.0, 0.0, 1.0]])
    rot = np.array([[c, -s, prior.centroid_px[0]], [s, c, prior.centroid_px[1]], [0, 0, 1.0]])
    return rot @ to_origin @ H


class PolarMatcher:
    """The pad's rotation at a place, by circular correlation of polar images.

    The template's inscribed disc is resampled on (angle, radius) = 360 x 48; an image disc
    the same way; their zero-mean, radius-weighted correlation over all 360 shifts (one FFT)
    gives the rotation and a normalised score (NCC in [-1, 1]) without keypoints. Independent of
    ECC's 8-parameter fit, the score also verifies ECC's result: on the sim's pad-free ground,
    ECC fits small templates to the texture with correlations up to ~0.9, but the polar NCC
    there stays below 0.6 (measured, see BackendParams.global_min_score).

    Args:
        template_levels: the pad at decreasing sizes, uint8 (h, w) each.
    """

    ANGLES = 360  # 1 deg steps
    RADII = 48
    REMAP_ROWS = 600 * RADII  # polar images per cv2.remap call (maps have < 2**15 rows)

    def __init__(self, template_levels: list[np.ndarray]) -> None:
        # Polar images are stored radius-major, (RADII, ANGLES): each row one radius over a full
        # turn, so the circular correlation is a row-wise DFT (cv2.dft, DFT_ROWS).
        self._w = (np.arange(self.RADII, dtype=np.float32) + 0.5)[:, None]  # area element ~ r
        phi = 2.0 * math.pi / self.ANGLES * np.arange(self.ANGLES)[None, :]
        rho = np.arange(self.RADII)[:, None] / self.RADII  # of the radius
        self._unit = ((rho * np.cos(phi)).astype(np.float32)[None],
                      (rho * np.sin(phi)).astype(np.float32)[None])
        # One polar template per template level (finest first): the image's disc is compared
        # with the level as sharp as the pad in the image (a sharp template against a small,
        # blurred pad scored 0.67 where the matching level scores ~0.8).
        self._levels = []
        for level in template_levels:
            th, tw = level.shape
            polar = self._polars(level, np.array([((tw - 1) / 2.0, (th - 1) / 2.0)]),
                                 np.array([0.5 * min(tw, th)]))[0]
            pt = polar - polar.mean()
            self._levels.append((float(min(tw, th)), polar.T, cv2.dft(pt, flags=cv2.DFT_ROWS),
                                 float(np.sqrt((pt * pt * self._w).sum()))))
        self.template = self._levels[0][1]  # (ANGLES, RADII), as _polar returns

    def _polar(self, img: np.ndarray, centre: tuple[float, float], radius: float) -> np.ndarray:
        """Polar image, rows = angle (0..2 pi, image x towards y), columns = radius, float32."""
        return self._polars(img, np.array([centre], np.float64), np.array([radius]))[0].T

    def _polars(self, img: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Polar images at several places, (N, RADII, ANGLES) float32, by one ``cv2.remap``.

        Sampled as ``cv2.warpPolar`` does (linear radius, r = j * radius / RADII; its maps round
        differently: a few samples of 17280 differ by one grey level, the NCCs by < 1e-4); one
        remap of stacked maps replaces N calls. Samples outside the image are 0 (a border left
        as it was made results unrepeatable).
        """
        n = len(centres)
        ux, uy = self._unit
        k = np.asarray(radii, np.float32)[:, None, None]
        cx, cy = (np.asarray(centres[:, i], np.float32)[:, None, None] for i in (0, 1))
        mx = (ux * k + cx).reshape(-1, self.ANGLES)
        my = (uy * k + cy).reshape(-1, self.ANGLES)
        out = np.empty((n * self.RADII, self.ANGLES), np.uint8)
        rows = self.REMAP_ROWS
        for r0 in range(0, len(out), rows):
            cv2.remap(img, mx[r0:r0 + rows], my[r0:r0 + rows], cv2.INTER_LINEAR,
                      dst=out[r0:r0 + rows], borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out.reshape(n, self.RADII, self.ANGLES).astype(np.float32)

    def rotation(self, gray: np.ndarray, centre: tuple[float, float], side_px: float
                 ) -> tuple[float, float]:
        """The pad's rotation at ``centre`` (pad side ``side_px``) and its polar NCC.

        Returns:
            (angle [rad] of the template x-axis in the image, NCC in [-1, 1]).
        """
        return self.rotations(gray, [centre], [side_px])[0]

    def rotations(self, gray: np.ndarray, centres: list[tuple[float, float]],
                  sides_px: list[float]) -> list[tuple[float, float]]:
        """:meth:`rotation` at several places at once: one remap, one row-wise DFT for all.

        Measured: 25 places in 2.6 ms where 25 one-place calls of ``warpPolar`` and numpy's
        FFT (along a strided axis, in complex128) took 4.5 ms.
        """
        if not centres:
            return []
        n = len(sides_px)
        sides = np.asarray(sides_px, np.float64)
        polars = self._polars(gray, np.asarray(centres, np.float64), 0.5 * sides)
        polars -= polars.reshape(n, -1).mean(axis=1)[:, None, None]
        weighted = polars * self._w
        energy = np.sqrt((weighted * polars).reshape(n, -1).sum(axis=1))
        spectra = cv2.dft(weighted.reshape(n * self.RADII, self.ANGLES), flags=cv2.DFT_ROWS)
        # the template level as sharp as the pad in the image (see __init__)
        levels = np.zeros(n, int)
        for j, side_px in enumerate(sides):
            while (levels[j] + 1 < len(self._levels)
                   and self._levels[levels[j]][0] > 1.3 * side_px):
                levels[j] += 1
        out: list[tuple[float, float]] = [(0.0, 0.0)] * n
        for i in np.unique(levels):
            (idx,) = np.nonzero(levels == i)
            _, _, tpl_spectrum, tpl_norm = self._levels[i]
            mine = spectra.reshape(n, self.RADII, self.ANGLES)[idx].reshape(-1, self.ANGLES)
            # Circular cross-correlation per radius (conjugate product of the packed spectra),
            # summed over the radii (the packed format is linear), back to angles.
            prod = cv2.mulSpectrums(mine, np.tile(tpl_spectrum, (len(idx), 1)),
                                    cv2.DFT_ROWS, conjB=True)
            corr = cv2.dft(prod.reshape(len(idx), self.RADII, self.ANGLES).sum(axis=1),
                           flags=cv2.DFT_INVERSE | cv2.DFT_ROWS | cv2.DFT_REAL_OUTPUT
                           | cv2.DFT_SCALE)
            best = np.argmax(corr, axis=1)
            for j, k, c in zip(idx, best, corr[np.arange(len(idx)), best], strict=True):
                norm = float(energy[j]) * tpl_norm
                out[j] = (2.0 * math.pi * int(k) / self.ANGLES, float(c / max(norm, 1e-9)))
        return out


class DirectBackend:
    """Keypoint-free tracking: ECC from the last homography (moved by the prior) or the prior.

    Without a last homography or a prior there is nothing to start from: the detection is
    invalid (use ``global`` or ``auto`` to acquire).

    Args:
        template_image: the pad, uint8 gray or BGR.
        params: backend parameters.
    """

    name = "direct"

    def __init__(self, template_image: np.ndarray, params: BackendParams | None = None) -> None:
        self.params = params or BackendParams()
        gray = to_gray(template_image)
        self.template_size_px = (int(gray.shape[1]), int(gray.shape[0]))
        self.aligner = EccAligner(gray, self.params)
        self.polar = PolarMatcher(self.aligner.levels)
        self._last_H: np.ndarray | None = None  # noqa: N815
        # ECC + polar NCC a small or acquired pad needs (raised per template by calibration)
        self.min_score = self.params.global_min_score
        self.min_score_tiny = self.params.global_min_score_tiny
        self.max_acquired_aspect = MAX_ACQUIRED_ASPECT

    def reset(self) -> None:
        """Forget the last homography."""
        self._last_H = None

    def refine(self, gray: np.ndarray, H0: np.ndarray, name: str,  # noqa: N803
               min_correlation: float, acquiring: bool = False,
               min_scores: tuple[float, float] | None = None) -> Detection:
        """ECC from ``H0``, validated; a detection in image px.

        Valid when the ECC correlation reaches ``min_correlation``, the quad is plausible,
        enough of it is in the image, and, when ``acquiring`` or the pad is small (ECC then
        fits texture too), the ECC correlation plus the polar NCC at the result reaches
        ``global_min_score`` (``min_scores``: (that, the tiny pad's) instead of this
        backend's calibrated pair).
        """
        # A track may follow the pad out of the frame; an acquisition needs it mostly inside
        # (the partial support fits pad-free noise better: calibration scores rose 0.04).
        det, ringed = self._refine(gray, H0, name, min_correlation, acquiring, ring=True,
                                   min_scores=min_scores)
        if acquiring and ringed and not det.valid:
            # An acquisition's start may be a part of the pad, whose grey then stands out from
            # the ground where the pad's does not (a blurred paper pad at 8 m: its white
            # symbol): the ring then holds ECC to a wrong pose. Without it, ECC is free to
            # find the whole pad (measured: 6 of 6 such frames found, none with the ring).
            det, _ = self._refine(gray, H0, name, min_correlation, acquiring, ring=False,
                                  min_scores=min_scores)
        return det

    def _refine(self, gray: np.ndarray, H0: np.ndarray, name: str,  # noqa: N803
                min_correlation: float, acquiring: bool, ring: bool,
                min_scores: tuple[float, float] | None = None) -> tuple[Detection, bool]:
        """:meth:`refine`'s one ECC and its checks; and whether a ring framed the template."""
        H, rho, why, region, ringed = self.aligner.refine(  # noqa: N806
            gray, H0, partial_support=not acquiring, ring=ring)
        return self._checked(gray, H, rho, why, region, name, min_correlation,
                             acquiring, min_scores), ringed

    def _checked(self, gray: np.ndarray, H: np.ndarray | None, rho: float, why: str,  # noqa: N803
                 region: SearchRegion | None, name: str, min_correlation: float,
                 acquiring: bool, min_scores: tuple[float, float] | None = None) -> Detection:
        """The detection ECC's result ``H`` makes, or why it is invalid (see :meth:`refine`)."""
        if H is None:
            return Detection(False, why, backend=name, search_region_px=_region_tuple(region))
        if rho < min_correlation:
            return Detection(False, f"ECC correlation {rho:.2f} < {min_correlation:g}",
                             backend=name, score=rho, search_region_px=_region_tuple(region))
        visible = visible_fraction(H, self.template_size_px, gray.shape[1], gray.shape[0])
        if visible < MIN_VISIBLE_FRACTION:
            # ECC correlates only the part inside the image: a sliver can correlate well.
            return Detection(False, f"only {visible:.0%} of the pad in the image", backend=name,
                             score=rho, search_region_px=_region_tuple(region))
        if acquiring or _quad_area(project(H, template_points(*self.template_size_px))[:4]) \
                < SMALL_PAD_PX ** 2:
            det = detection_from_homography(H, self.template_size_px, gray.shape[1],
                                            gray.shape[0], self.params, name, score=rho)
            if not det.valid:
                return det
            assert det.centroid_px is not None and det.width_px and det.height_px
            aspect = (max(det.width_px, det.height_px) / min(det.width_px, det.height_px)
                      if acquiring else 1.0)
            if aspect > self.max_acquired_aspect:
                return Detection(False, f"acquired quad {aspect:.2f}:1, at most "
                                 f"{self.max_acquired_aspect:g}:1", backend=name, score=rho,
                                 search_region_px=_region_tuple(region))
            _, ncc = self.polar.rotation(gray, (float(det.centroid_px[0]),
                                                float(det.centroid_px[1])),
                                         math.sqrt(det.width_px * det.height_px))
            side_px = math.sqrt(det.width_px * det.height_px)
            normal, tiny = min_scores or (self.min_score, self.min_score_tiny)
            min_score = tiny if side_px < TINY_PAD_PX else normal
            if rho + ncc < min_score:
                return Detection(False, f"ECC {rho:.2f} + polar NCC {ncc:.2f} < "
                                 f"{min_score:g}", backend=name,
                                 score=rho + ncc, search_region_px=_region_tuple(region))
            det.score = rho + ncc
            det.search_region_px = _region_tuple(region)
            return det
        det = detection_from_homography(H, self.template_size_px, gray.shape[1], gray.shape[0],
                                        self.params, name, score=rho)
        det.search_region_px = _region_tuple(region)
        return det

    def starts(self, prior: Prior | None) -> list[np.ndarray]:
        """The initial homographies to try.

        The last one (moved by the prior), else the prior's own at each of the four quarter
        turns.
        """
        if self._last_H is not None:
            return [self._last_H if prior is None
                    else moved_by_prior(self._last_H, self.template_size_px, prior)]
        if prior is None:
            return []
        if prior.homography is not None:
            return [prior.homography]
        return [homography_from_prior(prior, self.template_size_px, k) for k in range(4)]

    def detect(self, image: np.ndarray, prior: Prior | None = None,
               sides_px: Sides | None = None) -> Detection:
        """Refine from the last homography or the prior (see :meth:`starts`)."""
        gray = to_gray(image)
        best = Detection(False, "direct: no last homography and no prior", backend=self.name)
        for H0 in self.starts(prior):  # noqa: N806
            det = within_sides(self.refine(gray, H0, self.name,
                                           self.params.direct_min_correlation), sides_px)
            if det.valid and (not best.valid or (det.score or 0) > (best.score or 0)):
                best = det
            elif not best.valid:
                best = det
        self._last_H = best.homography if best.valid else None
        return best


CALIBRATION_FRAMES = 8  # pad-free 1/f-noise frames a template's made-up score is taken over
CALIBRATION_MARGIN = 0.1  # thresholds sit this far above that score
CALIBRATION_BLUR_PX = 2.0  # [px] Gaussian sigma of the blurred copies the tiny threshold sees
_made_up_scores: dict[tuple[bytes, str], tuple[float, float]] = {}


@functools.lru_cache(maxsize=1)
def _noise_frames(width_px: int = 640, height_px: int = 480) -> tuple[np.ndarray, ...]:
    """Pad-free frames of 1/f ("pink") noise, the spectrum of natural ground; fixed seeds."""
    frames = []
    fy = np.fft.fftfreq(height_px)[:, None]
    fx = np.fft.rfftfreq(width_px)[None, :]
    radius = np.hypot(fx, fy)
    radius[0, 0] = 1.0
    for seed in range(CALIBRATION_FRAMES):
        white = np.random.default_rng(seed).standard_normal((height_px, width_px))
        img = np.fft.irfft2(np.fft.rfft2(white) / radius, s=(height_px, width_px))
        img = (img - img.mean()) / img.std() * 25.0 + 110.0
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
    return tuple(frames)


@functools.lru_cache(maxsize=1)
def _blurred_noise_frames() -> tuple[np.ndarray, ...]:
    """:func:`_noise_frames` blurred by ``CALIBRATION_BLUR_PX`` (a defocused or moving camera)."""
    return tuple(cv2.GaussianBlur(f, (0, 0), CALIBRATION_BLUR_PX) for f in _noise_frames())


def made_up_scores(search: GlobalBackend, template_gray: np.ndarray) -> tuple[float, float]:
    """The best ECC + polar NCC ``search`` reaches on pad-free noise: (sharp, sharp or blurred).

    0 where nothing fits. A textured template (a photo) fits texture far better than a bold,
    plain one: this is how much better, measured once per template and parameters (cached),
    before any frame. Blurred noise is fitted better still by small pads: a white page with
    fine text made up 13 pads in 500 pad-free frames of ``padland eval vision`` (16-20 px fits
    scoring 1.69-1.72, 11 in its blur condition) at a threshold from sharp noise alone
    (1.58 + 0.1); its best on the blurred noise was 1.70.
    """
    key = (hashlib.sha1(template_gray.tobytes() + repr(template_gray.shape).encode()).digest(),
           repr(search.params))
    if key not in _made_up_scores:
        direct = search.direct
        direct.min_score = direct.min_score_tiny = 0.0  # every fit that ECC accepts
        direct.max_acquired_aspect = math.inf  # of any shape: the bound comes on top

        def best(frames: tuple[np.ndarray, ...]) -> float:
            scores = [det.score for det in (search.search(f, None) for f in frames)
                      if det.valid and det.score is not None]
            return max(scores, default=0.0)

        sharp = best(_noise_frames())
        _made_up_scores[key] = (sharp, max(sharp, best(_blurred_noise_frames())))
        direct.max_acquired_aspect = MAX_ACQUIRED_ASPECT
    return _made_up_scores[key]


def _square_blobs(strong: np.ndarray, min_side: float, min_density: float = 0.0
                  ) -> list[tuple[float, float, float]]:
    """Square-ish blobs of the binary map ``strong`` (closed over 5 px): (x, y, side) [px].

    A blob is kept when its rotated bounding box is at least ``min_side`` a side, at most 2.5:1,
    and at least ``min_density`` of its closed area is set in ``strong`` itself; largest first.
    """
    closed = cv2.morphologyEx(strong, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(closed)
    out = []
    for j in range(1, n):
        area = stats[j, cv2.CC_STAT_AREA]
        if area < min_side ** 2:
            continue
        x0, y0 = stats[j, cv2.CC_STAT_LEFT], stats[j, cv2.CC_STAT_TOP]
        bw, bh = stats[j, cv2.CC_STAT_WIDTH], stats[j, cv2.CC_STAT_HEIGHT]
        mine = labels[y0:y0 + bh, x0:x0 + bw] == j
        if min_density > 0.0 and np.count_nonzero(strong[y0:y0 + bh, x0:x0 + bw][mine]) \
                < min_density * area:
            continue
        ys, xs = np.nonzero(mine)
        pts = np.column_stack((xs + x0, ys + y0)).astype(np.float32)
        (cx, cy), (rw, rh), _ = cv2.minAreaRect(pts)
        if min(rw, rh) < min_side or max(rw, rh) > 2.5 * min(rw, rh):
            continue
        out.append((float(area), float(cx), float(cy), math.sqrt(rw * rh)))
    out.sort(reverse=True)
    return [(x, y, side) for _, x, y, side in out]


SATURATED_GREY = 250  # a work-image pixel this bright is clipped (see saturated_search)
DISC_FRAC = 0.45  # of a side: the inscribed disc an exposure's histograms are taken over


def _disc(shape: tuple[int, ...], centre: tuple[float, float], radius: float) -> np.ndarray:
    """Boolean mask of the pixels within ``radius`` of ``centre`` in an image of ``shape``."""
    yy, xx = np.ogrid[:shape[0], :shape[1]]
    return (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= radius ** 2


def _on_blob(det: Detection, centre_px: tuple[float, float], side_px: float) -> bool:
    """Whether a blob's ``det`` is valid and stays on the blob.

    Centre within 0.3 of the blob's side, side 0.7-1.4x. (How square it is, every acquisition
    checks: ``MAX_ACQUIRED_ASPECT``.)
    """
    if not det.valid:
        return False
    assert det.centroid_px is not None and det.width_px and det.height_px
    found_px = math.sqrt(det.width_px * det.height_px)
    return (math.hypot(det.centroid_px[0] - centre_px[0], det.centroid_px[1] - centre_px[1])
            <= 0.3 * side_px and 0.7 <= found_px / side_px <= 1.4)


class ColourBlobs:
    """Where a colour frame shows the pad's colours more than the rest of it does.

    Grey alone can hide a pad that any eye finds at once: a green circuit board photo is as
    bright as the sim's khaki grass, and its radially averaged grey is nearly flat, so the
    radial NCC peaked on its central chip at a quarter of its size, or elsewhere (3.5 m: found
    in 12 of 42 frames). Its colours are rare on the ground. Per (hue, saturation) bin, the
    template's share of pixels over the frame's is a likelihood ratio of pad against ground
    (Swain and Ballard's ratio histogram; the ground is most of the frame, so no ground model
    is needed); pixels whose ratio reaches ``MIN_RATIO`` and which are set in at least
    ``MIN_DENSITY`` of their closed blob (a dark frame's noise gives scattered hues) are the
    pad's candidates. Chromatic pixels only (saturation >= ``S_MIN``, value >= ``V_MIN``),
    and only for templates with at least ``MIN_CHROMATIC_FRACTION`` of them: a grey or white
    pad has no colour to find (see :attr:`available`).
    """

    H_BINS, S_BINS = 30, 16
    S_MIN, V_MIN = 40, 30
    MIN_RATIO = 3.0
    MIN_DENSITY = 0.5
    MIN_CHROMATIC_FRACTION = 0.2
    TEMPLATE_PX = 128  # the template's histogram is taken at this size

    def __init__(self, template_bgr: np.ndarray) -> None:
        small = cv2.resize(template_bgr, (self.TEMPLATE_PX, self.TEMPLATE_PX),
                           interpolation=cv2.INTER_AREA)
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        chromatic = self._chromatic(hsv)
        self.chromatic_fraction = np.count_nonzero(chromatic) / chromatic.size
        self._template_share = self._histogram(hsv, chromatic) / chromatic.size

    @property
    def available(self) -> bool:
        """Whether the template has enough colour for this to find it."""
        return self.chromatic_fraction >= self.MIN_CHROMATIC_FRACTION

    def _chromatic(self, hsv: np.ndarray) -> np.ndarray:
        return cv2.inRange(hsv, (0, self.S_MIN, self.V_MIN), (180, 255, 255))

    def _histogram(self, hsv: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return cv2.calcHist([hsv], [0, 1], mask, [self.H_BINS, self.S_BINS], [0, 180, 0, 256])

    def blobs(self, bgr: np.ndarray, min_side_px: float) -> list[tuple[float, float, float]]:
        """(x, y, side) [px of ``bgr``] of the pad-coloured blobs in ``bgr``, largest first."""
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        chromatic = self._chromatic(hsv)
        frame_share = self._histogram(hsv, chromatic) / chromatic.size
        ratio = self._template_share / np.maximum(frame_share, 1.0 / chromatic.size)
        likely = (ratio >= self.MIN_RATIO).astype(np.float32)
        pad_coloured = cv2.calcBackProject([hsv], [0, 1], likely, [0, 180, 0, 256], 1)
        pad_coloured &= chromatic  # 1 where likely, 0 elsewhere
        return _square_blobs(pad_coloured, min_side_px, self.MIN_DENSITY)


class GlobalBackend:
    """(Re)acquisition without keypoints: rotation-invariant NCC, polar rotation search, ECC.

    1. The frame (or a region) is downscaled to ``global_frame_width_px`` wide; a radially
       averaged copy of the template (rotation invariant) is matched with
       ``TM_CCOEFF_NORMED`` at pad sizes from ``global_min_pad_px`` up in steps of
       ``global_scale_step`` (on a further halved frame for big sizes, so templates stay small).
    2. At the best peaks, a polar image of the frame around the peak is circularly
       correlated with the template's over a full turn (1 deg steps): the rotation, all four
       quarter turns included, comes from the template.
    3. ECC refines the similarity to a homography; a candidate is valid only when its ECC
       correlation reaches ``global_min_correlation`` and the quad is plausible.

    Args:
        template_image: the pad, uint8 gray or BGR.
        params: backend parameters.
    """

    name = "global"
    MAX_TEMPLATE_PX = 40  # [px] NCC templates at most this side (a coarser frame otherwise)

    def __init__(self, template_image: np.ndarray, params: BackendParams | None = None) -> None:
        self.params = params or BackendParams()
        gray = to_gray(template_image)
        self.template_size_px = (int(gray.shape[1]), int(gray.shape[0]))
        self.template_gray = gray
        self.direct = DirectBackend(gray, self.params)
        self.polar = self.direct.polar
        colour = ColourBlobs(template_image) if template_image.ndim == 3 else None
        self.colour = colour if colour is not None and colour.available else None
        # Radial profile over [0, 0.5] of the pad's side, rotation-averaged.
        self._profile = self.polar.template.mean(axis=0)
        self._profile_r = (np.arange(PolarMatcher.RADII) + 0.5) / PolarMatcher.RADII * 0.5
        self._radial_cache: dict[int, np.ndarray] = {}
        if self.params.global_calibrate:
            # The tiny threshold also over blurred noise: below 30 px, blur is where ECC fits
            # texture best (the made-up pads of a page were tiny and mostly blurred). Sizes
            # above keep the sharp floor: with the blurred one too, that page's detection fell
            # from 76 to 50 % (docs/vision.md, *Calibration on blurred noise*).
            sharp, blurred = made_up_scores(self, gray)
            self.direct.min_score = max(self.params.global_min_score, sharp + CALIBRATION_MARGIN)
            self.direct.min_score_tiny = max(self.params.global_min_score_tiny,
                                             blurred + CALIBRATION_MARGIN)

    def reset(self) -> None:
        """Nothing to forget (acquisition is per frame)."""

    def _radial_template(self, side_px: int) -> np.ndarray:
        """The rotation-averaged pad disc, ``side_px`` square, float32."""
        t = self._radial_cache.get(side_px)
        if t is None:
            c = (side_px - 1) / 2.0
            yy, xx = np.mgrid[0:side_px, 0:side_px]
            rho = np.hypot(xx - c, yy - c) / side_px
            t = np.interp(rho, self._profile_r, self._profile).astype(np.float32)
            self._radial_cache[side_px] = t
        return t

    def _recentre(self, gray: np.ndarray, x: float, y: float, side_px: float
                  ) -> tuple[float, float]:
        """The radial-template NCC peak within half a side of (x, y), for this side [px]."""
        q = max(1.0, side_px / 32.0)  # work at most 32 px templates
        half = 1.0 * side_px
        h, w = gray.shape
        x0, y0 = max(int(x - half), 0), max(int(y - half), 0)
        x1, y1 = min(int(x + half) + 2, w), min(int(y + half) + 2, h)
        region = SearchRegion(x0, y0, x1, y1, 1.0 / q)
        win = work_image(gray, region).astype(np.float32)
        n = max(5, int(round(side_px / q)))
        if n + 2 >= min(win.shape):
            return x, y
        res = cv2.matchTemplate(win, self._radial_template(n), cv2.TM_CCOEFF_NORMED)
        _, _, _, (px, py) = cv2.minMaxLoc(res)
        fx, fy = _subpixel_peak(res, px, py)
        (ix, iy), = region.points_to_image(np.array([[fx + (n - 1) / 2.0, fy + (n - 1) / 2.0]]))
        return float(ix), float(iy)

    def _polish(self, gray: np.ndarray, cand: tuple) -> tuple:
        """A ranked candidate moved to the best polar NCC nearby.

        The radial NCC's size is coarse (steps of global_scale_step, and a ring-shaped pad
        matches at several sizes, off-centre), and the polar NCC of a small pad drops with a
        pixel of centre error: at sizes 0.75-1.3x, the radial peak is found again close by
        and scored by the polar NCC, as is the candidate's own centre at that size (the radial
        peak of a pad whose rotation average is nearly flat can jump away: measured 50 px on a
        dark square logo); the best is then moved uphill, two rounds of steps of 4 % and 2 % of
        its side (at least half a pixel). Measured: a 48 px logo found in 45 of 48 cold frames
        instead of 37, for 1.17x the search time.
        """
        ncc, score, x, y, side_px, angle, cell_px = cand
        cur = (ncc, angle, x, y, side_px)
        tries = [(f, True) for f in (0.75, 0.87, 1.0, 1.15, 1.3)]
        tries += [(f, False) for f in (0.87, 0.93, 1.0, 1.07)]
        places = [(self._recentre(gray, x, y, side_px * f) if recentre else (x, y), side_px * f)
                  for f, recentre in tries]
        found = self.polar.rotations(gray, [c for c, _ in places], [sz for _, sz in places])
        for ((tx, ty), sz), (a, n) in zip(places, found, strict=True):
            if n > cur[0]:
                cur = (n, a, tx, ty, sz)
        step = max(0.5, 0.04 * cur[4])
        for _ in range(2):  # at most 2 rounds of 4 polar NCCs
            if step < 0.5:
                break
            _, _, cx, cy, cs = cur
            moved = False
            moves = [(cx + dx, cy + dy) for dx, dy in
                     ((-step, 0.0), (step, 0.0), (0.0, -step), (0.0, step))]
            for (mx, my), (a, n) in zip(moves, self.polar.rotations(gray, moves, [cs] * 4),
                                        strict=True):
                if n > cur[0]:
                    cur, moved = (n, a, mx, my, cs), True
            if not moved:
                step /= 2.0
        ncc, angle, x, y, side_px = cur
        return (ncc, score, x, y, side_px, angle, cell_px)

    def _blobs(self, work: np.ndarray) -> list[tuple[float, float, float]]:
        """Places in the work image dense in strong edges, as (x, y, side) [work px].

        A textured pad (a photo) has a nearly flat rotation average, so the radial NCC misses
        it once it is small; but it is far richer in strong edges than the ground around it.
        Pixels whose gradient exceeds ``global_blob_gradient`` x the frame's median, closed
        over a few px, form blobs; a square-ish blob's rotated bounding box gives a candidate.
        Measured on sim renders at 1-8 m, 6 yaws: the blob is within 0.2 of a side of the
        pad's centre in 41-42 of 42 frames on a photo, a small logo and the three project pads,
        with 1 blob per frame (median), in ~4 ms.
        """
        gx = cv2.Sobel(work, cv2.CV_32F, 1, 0)
        gy = cv2.Sobel(work, cv2.CV_32F, 0, 1)
        mag = cv2.magnitude(gx, gy)
        strong = (mag > self.params.global_blob_gradient * float(np.median(mag))).astype(np.uint8)
        return _square_blobs(strong, self.params.global_min_pad_px / 2.0)

    def _work_region(self, gray: np.ndarray, region: SearchRegion | None) -> SearchRegion:
        """``region`` (None: the whole frame) scaled to ``global_frame_width_px`` wide, at most."""
        h, w = gray.shape
        base = region or SearchRegion.full(w, h)
        k = min(1.0, self.params.global_frame_width_px / (base.x1_px - base.x0_px))
        return SearchRegion(base.x0_px, base.y0_px, base.x1_px, base.y1_px, k)

    def candidates(self, gray: np.ndarray, region: SearchRegion | None,
                   sizes_px: tuple[float, float] | None = None
                   ) -> list[tuple[float, float, float, float, float]]:
        """Candidates (polar NCC, x, y, side, angle) [px, rad], best first, at distinct places.

        At most ``global_candidates`` of them.

        Args:
            gray: the frame.
            region: the part searched (None: all of it).
            sizes_px: (smallest, largest) pad side searched [image px], None for all.
        """
        base = self._work_region(gray, region)
        k = base.scale
        frames = [work_image(gray, base).astype(np.float32)]
        if _max_gradient(frames[0]) < self.params.global_min_gradient:
            return []
        while min(frames[-1].shape) >= 48:
            frames.append(cv2.resize(frames[-1], None, fx=0.5, fy=0.5,
                                     interpolation=cv2.INTER_AREA))
        lo_px = self.params.global_min_pad_px
        hi_px = min(frames[0].shape) * 1.0
        if sizes_px is not None:
            lo_px = max(lo_px, sizes_px[0] * k)
            hi_px = min(hi_px, sizes_px[1] * k)
        peaks: list[tuple[float, float, float, float]] = []
        side = lo_px
        while side <= hi_px:
            level = 0
            while side / 2 ** level > self.MAX_TEMPLATE_PX and level + 1 < len(frames):
                level += 1
            f = frames[level]
            n = max(5, int(round(side / 2 ** level)))
            if n < min(f.shape):
                tpl = self._radial_template(n)
                res = cv2.matchTemplate(f, tpl, cv2.TM_CCOEFF_NORMED)
                _, score, _, (px, py) = cv2.minMaxLoc(res)
                fx, fy = _subpixel_peak(res, px, py)
                # peak centre at level px -> work (level 0) px -> image px
                cx = (fx + (n - 1) / 2.0 + 0.5) * 2 ** level - 0.5
                cy = (fy + (n - 1) / 2.0 + 0.5) * 2 ** level - 0.5
                (ix, iy), = base.points_to_image(np.array([[cx, cy]]))
                peaks.append((float(score), float(ix), float(iy), n * 2 ** level / k,
                              2 ** level / k))
            side *= self.params.global_scale_step
        blobs = []
        if self.params.global_blobs:
            places = []
            for x, y, side_px in self._blobs(frames[0]):
                (ix, iy), = base.points_to_image(np.array([[x, y]]))
                if lo_px <= side_px <= hi_px:
                    places.append((float(ix), float(iy), side_px / k))
            found = self.polar.rotations(gray, [(x, y) for x, y, _ in places],
                                         [sz for _, _, sz in places])
            blobs = [(ncc, 0.0, x, y, sz, angle, 1.0 / k)
                     for (x, y, sz), (angle, ncc) in zip(places, found, strict=True)]
            blobs.sort(reverse=True)
        # Rank the per-size peaks by the polar NCC at their best rotation (the radial NCC alone
        # is weak for pads whose rotation average is nearly flat), keep distinct places.
        found = self.polar.rotations(gray, [(x, y) for _, x, y, _, _ in peaks],
                                     [side_px for _, _, _, side_px, _ in peaks])
        ranked = [(ncc, score, x, y, side_px, angle, cell_px) for (score, x, y, side_px, cell_px),
                  (angle, ncc) in zip(peaks, found, strict=True)]
        ranked.sort(reverse=True)
        if ranked and ranked[0][0] < self.params.global_min_polar_ncc:
            ranked = []
        # The polar NCC of a small pad is sensitive to a pixel of centre error: polish the
        # best few on a half-cell grid of centres, then on sizes +-10 %.
        for i in range(min(len(ranked), 2 * self.params.global_candidates)):
            ranked[i] = self._polish(gray, ranked[i])
        ranked.sort(reverse=True)
        kept: list[tuple[float, float, float, float, float]] = []

        def keep(cand: tuple) -> None:
            ncc, _, x, y, side_px, angle, _ = cand
            # distinct: another place, or the same place at a clearly different size
            if all(math.hypot(x - q[1], y - q[2]) > 0.3 * min(side_px, q[3])
                   or max(side_px / q[3], q[3] / side_px) > 1.15 for q in kept):
                kept.append((ncc, x, y, side_px, angle))
        for cand in ranked:
            if len(kept) == self.params.global_candidates:
                break
            keep(cand)
        # The best blobs are verified too, whatever their polar NCC (their size is rough: the
        # polish tries 0.75-1.3x): the ECC verification then scores them with the others.
        for cand in blobs[:self.params.global_blob_candidates]:
            keep(self._polish(gray, cand))
        return kept

    def search(self, gray: np.ndarray, region: SearchRegion | None,
               sizes_px: tuple[float, float] | None = None, name: str = "global",
               colour: np.ndarray | None = None) -> Detection:
        """Candidates in ``region``, each verified by rotation search and ECC; the best.

        With ``colour`` (the BGR frame ``gray`` is of), a search that found nothing tries the
        pad-coloured blobs too (:meth:`colour_search`).
        """
        best = Detection(False, "global: no candidate", backend=name,
                         search_region_px=_region_tuple(region))
        for _, x, y, side, angle in self.candidates(gray, region, sizes_px):
            H0 = _similarity(self.template_size_px, (x, y), side, angle)  # noqa: N806
            det = within_sides(self.direct.refine(gray, H0, name,
                                                  self.params.global_min_correlation,
                                                  acquiring=True), sizes_px)
            det.search_region_px = _region_tuple(region)
            if det.valid and (not best.valid or (det.score or 0) > (best.score or 0)):
                best = det
            elif not best.valid and det.score is not None:
                best = det
        if not best.valid and colour is not None and self.colour is not None:
            found = self.colour_search(gray, colour, region, sizes_px, name)
            if found is not None:
                return found
        if not best.valid:
            found = self.saturated_search(gray, region, sizes_px, name)
            if found is not None:
                return found
        return best

    def colour_search(self, gray: np.ndarray, colour: np.ndarray, region: SearchRegion | None,
                      sizes_px: tuple[float, float] | None, name: str) -> Detection | None:
        """The pad at a pad-coloured blob (:class:`ColourBlobs`), or None.

        Each of the largest ``global_blob_candidates`` blobs gets its rotation from the polar
        NCC, then ECC. The score it needs is the uncalibrated ``global_min_score`` pair, not
        the template's calibrated one: the calibration raises the score for templates whose
        grey fits grey texture (a photo: to 1.73-1.79), and a blob of the pad's own colours,
        rare on the ground, is no grey texture. The result must stay on its blob (centre
        within 0.3 of its side, side 0.7-1.4x). Measured, ``padland eval vision`` grid: a
        circuit-board photo 56.5 -> 100 % (blurred at 3.5-8 m it scored 1.75-1.77 against
        its calibrated 1.79), 0 of 500 pad-free frames.
        """
        base = self._work_region(gray, region)
        k = base.scale
        blobs = self.colour.blobs(work_image(colour, base), self.params.global_min_pad_px / 2.0)
        floor = (self.params.global_min_score, self.params.global_min_score_tiny)
        for x, y, side in blobs[:self.params.global_blob_candidates]:
            (ix, iy), = base.points_to_image(np.array([[x, y]]))
            side_px = side / k
            if sizes_px is not None and not sizes_px[0] <= side_px <= sizes_px[1]:
                continue
            (angle, ncc), = self.polar.rotations(gray, [(float(ix), float(iy))], [side_px])
            ncc, _, cx, cy, cs, angle, _ = self._polish(
                gray, (ncc, 0.0, float(ix), float(iy), side_px, angle, 1.0 / k))
            H0 = _similarity(self.template_size_px, (cx, cy), cs, angle)  # noqa: N806
            det = within_sides(self.direct.refine(gray, H0, name,
                                                  self.params.global_min_correlation,
                                                  acquiring=True, min_scores=floor), sizes_px)
            if _on_blob(det, (float(ix), float(iy)), side_px):
                det.search_region_px = _region_tuple(region)
                return det
        return None

    def _exposure_lut(self, gray: np.ndarray, centre_px: tuple[float, float], side_px: float
                      ) -> np.ndarray:
        """The grey map that gives the template the frame's histogram at a candidate.

        Over the inscribed disc (``DISC_FRAC`` of the side: rotation invariant) of the
        template level nearest the pad's size and of the frame around ``centre_px``, each
        template grey goes to the frame's grey at the same quantile (histogram
        specification): clipping, gamma and per-channel saturation alike, as long as the
        camera's response is monotone.
        """
        levels = self.direct.aligner.levels
        i = min(range(len(levels)), key=lambda j: abs(max(levels[j].shape) - side_px))
        level = levels[i]
        lh, lw = level.shape
        tpl = np.sort(level[_disc(level.shape, ((lw - 1) / 2, (lh - 1) / 2),
                                  DISC_FRAC * min(lh, lw))])
        r = DISC_FRAC * side_px
        x, y = centre_px
        x0, y0 = max(0, int(x - r)), max(0, int(y - r))
        win = gray[y0:int(y + r) + 2, x0:int(x + r) + 2]
        seen = np.sort(win[_disc(win.shape, (x - x0, y - y0), r)])
        if not len(seen) or not len(tpl):
            return np.arange(256, dtype=np.uint8)
        # template grey -> its quantile (mid-rank) -> the frame's grey at that quantile
        below = np.searchsorted(tpl, np.arange(256), side="left")
        upto = np.searchsorted(tpl, np.arange(256), side="right")
        quantile = (below + upto) / (2.0 * len(tpl))
        lut = np.interp(quantile, (np.arange(len(seen)) + 0.5) / len(seen), seen)
        return np.clip(np.rint(lut), 0, 255).astype(np.uint8)

    def saturated_search(self, gray: np.ndarray, region: SearchRegion | None,
                         sizes_px: tuple[float, float] | None, name: str) -> Detection | None:
        """The pad at a blob of clipped highlights, aligned with a template exposed alike.

        Overexposed, a light pad clips to a nearly plain white shape: the grey search's ECC
        compares the template's greys with a flat 255 (a light-blue folder icon: correlation
        0.44-0.78 in all 42 bright grid frames, none found). Pixels of the work image at
        ``SATURATED_GREY`` or more form blobs (:func:`_square_blobs`, at least half dense); at
        each of the largest ``global_blob_candidates``, the template is given the frame's
        histogram there (:meth:`_exposure_lut`): what the camera did to it, whatever the gain.
        That template's polar NCC gives the rotation and its ECC the homography, with the
        uncalibrated score pair (as :meth:`colour_search`: a dense clipped square is no ground
        texture), and the result must stay on its blob (:func:`_on_blob`). Runs only when
        everything else found nothing. Measured (``padland eval vision``): the folder icon's
        bright grid frames 0 -> 42 of 42, no pad made up in 500 pad-free frames.
        """
        base = self._work_region(gray, region)
        k = base.scale
        work = work_image(gray, base)
        clipped = (work >= SATURATED_GREY).astype(np.uint8)
        min_side = self.params.global_min_pad_px / 2.0
        if cv2.countNonZero(clipped) < min_side ** 2:
            return None
        floor = (self.params.global_min_score, self.params.global_min_score_tiny)
        blobs = _square_blobs(clipped, min_side, 0.5)
        for x, y, side in blobs[:self.params.global_blob_candidates]:
            (ix, iy), = base.points_to_image(np.array([[x, y]]))
            side_px = side / k
            if sizes_px is not None and not sizes_px[0] <= side_px <= sizes_px[1]:
                continue
            exposed = DirectBackend(cv2.LUT(self.template_gray, self._exposure_lut(
                gray, (float(ix), float(iy)), side_px)), self.params)
            (angle, _), = exposed.polar.rotations(gray, [(float(ix), float(iy))], [side_px])
            H0 = _similarity(self.template_size_px, (float(ix), float(iy)), side_px, angle)  # noqa: N806
            det = within_sides(exposed.refine(gray, H0, name, self.params.global_min_correlation,
                                              acquiring=True, min_scores=floor), sizes_px)
            if _on_blob(det, (float(ix), float(iy)), side_px):
                det.search_region_px = _region_tuple(region)
                return det
        return None

    def detect(self, image: np.ndarray, prior: Prior | None = None,
               sides_px: Sides | None = None) -> Detection:
        """Search around the prior (sizes 0.6-1.6x the prior's) if given, else the frame.

        Only sizes within ``sides_px`` too, when given.
        """
        gray = to_gray(image)
        colour = image if image.ndim == 3 else None
        if prior is not None:
            side = math.sqrt(max(prior.width_px * prior.height_px, 1.0))
            region = SearchRegion.around(prior_corners(prior), gray.shape[1], gray.shape[0],
                                         self.params.roi_margin_frac, self.params.roi_min_side_px,
                                         1e9)
            if region is not None:
                return self.search(gray, region, _both((0.6 * side, 1.6 * side), sides_px),
                                   self.name, colour)
        return self.search(gray, None, sides_px, self.name, colour)


class FiducialBackend:
    """ArUco / AprilTag markers (``cv2.aruco``): the homography from the markers' corners.

    The markers are found once in the template (their ids, corners in template px); in a
    frame, every detected marker with a known id gives four correspondences, and the
    homography is fitted to all of them (least squares for one marker, RANSAC for several).

    Args:
        template_image: the pad, uint8 gray or BGR, with at least one marker of the
            dictionary (and, if ``fiducial_ids`` is set, of those ids).
        params: backend parameters.

    Raises:
        ValueError: for an unknown dictionary or a template without usable markers.
    """

    name = "fiducial"
    TEMPLATE_MARGIN_PX = 16  # white margin around the template so markers at its edge are found
    RANSAC_REPROJ_PX = 3.0

    def __init__(self, template_image: np.ndarray, params: BackendParams | None = None) -> None:
        self.params = params or BackendParams()
        gray = to_gray(template_image)
        self.template_size_px = (int(gray.shape[1]), int(gray.shape[0]))
        dict_id = getattr(cv2.aruco, self.params.fiducial_dictionary, None)
        if not self.params.fiducial_dictionary.startswith("DICT_") or dict_id is None:
            raise ValueError(f"unknown fiducial dictionary {self.params.fiducial_dictionary!r} "
                             "(a cv2.aruco name such as DICT_APRILTAG_36h11 or DICT_4X4_50)")
        aruco_params = cv2.aruco.DetectorParameters()
        aruco_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._aruco = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(dict_id), aruco_params)
        # Markers are looked for at several template scales: the detector's adaptive threshold
        # windows (<= 23 px) miss a marker whose modules are much bigger than that.
        m = self.TEMPLATE_MARGIN_PX
        found: dict[int, list[np.ndarray]] = {}
        k = 1.0
        while k * min(gray.shape) >= 64:
            level = gray if k == 1.0 else cv2.resize(gray, None, fx=k, fy=k,
                                                     interpolation=cv2.INTER_AREA)
            padded = cv2.copyMakeBorder(level, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
            corners, ids, _ = self._aruco.detectMarkers(padded)
            per_level: dict[int, list[np.ndarray]] = {}
            for marker_id, c in zip([] if ids is None else ids.ravel(), corners, strict=True):
                # back to full-template px (pixel centres)
                per_level.setdefault(int(marker_id), []).append(
                    (c.reshape(4, 2).astype(np.float64) - m + 0.5) / k - 0.5)
            for marker_id, cs in per_level.items():
                found.setdefault(marker_id, cs)  # the finest level that saw it
            k *= 0.5
        wanted = set(self.params.fiducial_ids) or set(found)
        # markers that appear once (a repeated id is ambiguous)
        self.markers: dict[int, np.ndarray] = {
            i: cs[0] for i, cs in found.items() if i in wanted and len(cs) == 1}
        if not self.markers:
            which = (f"ids {sorted(self.params.fiducial_ids)}" if self.params.fiducial_ids
                     else "any id")
            raise ValueError(f"the pad template has no {self.params.fiducial_dictionary} marker "
                             f"of {which} (found {sorted(found) or 'none'})")
        self.marker_side_px = {i: float(np.sqrt(_quad_area(c))) for i, c in self.markers.items()}
        self.direct = DirectBackend(gray, self.params) if self.params.fiducial_refine else None

    def reset(self) -> None:
        """Nothing to forget (markers are found per frame)."""

    def detect(self, image: np.ndarray, prior: Prior | None = None,
               sides_px: Sides | None = None) -> Detection:
        """Find the markers, in the region around the prior if given, else the whole frame."""
        gray = to_gray(image)
        region = None
        if prior is not None:
            region = SearchRegion.around(prior_corners(prior), gray.shape[1], gray.shape[0],
                                         self.params.roi_margin_frac, self.params.roi_min_side_px,
                                         1e9)
        det = within_sides(self.search(gray, region), sides_px)
        if not det.valid and region is not None:
            det = within_sides(self.search(gray, None), sides_px)
        return det

    def search(self, gray: np.ndarray, region: SearchRegion | None,
               name: str = "fiducial") -> Detection:
        """Markers in ``region`` (None: the whole frame) -> homography -> detection."""
        corners, ids, _ = self._aruco.detectMarkers(work_image(gray, region))
        tpl_pts, img_pts = [], []
        for marker_id, c in zip([] if ids is None else ids.ravel(), corners, strict=True):
            known = self.markers.get(int(marker_id))
            if known is not None:
                tpl_pts.append(known)
                pts = c.reshape(4, 2)
                img_pts.append(pts if region is None else region.points_to_image(pts))
        n = len(tpl_pts)
        if n == 0:
            return Detection(False, "no known marker", backend=name,
                             search_region_px=_region_tuple(region))
        src = np.concatenate(tpl_pts).astype(np.float32)
        dst = np.concatenate(img_pts).astype(np.float32)
        if n == 1:
            H, mask = cv2.findHomography(src, dst, 0)  # noqa: N806
        else:
            H, mask = cv2.findHomography(src, dst, cv2.RANSAC, self.RANSAC_REPROJ_PX)  # noqa: N806
        if H is None:
            return Detection(False, f"homography: none from {n} markers", matches=4 * n,
                             backend=name, search_region_px=_region_tuple(region))
        det = detection_from_homography(H, self.template_size_px, gray.shape[1], gray.shape[0],
                                        self.params, name, matches=4 * n,
                                        inliers=int(np.count_nonzero(mask)))
        det.search_region_px = _region_tuple(region)
        if det.valid and self.direct is not None:
            refined = self.direct.refine(gray, H, name + "+direct",
                                         self.params.direct_min_correlation)
            if refined.valid:
                refined.matches, refined.inliers = det.matches, det.inliers
                refined.search_region_px = det.search_region_px
                return refined
        return det


TRACK_BOUNDS_SLACK = 0.4  # see AutoBackend.track_bounds


class AutoBackend:
    """Acquire globally, track with ECC around the prediction, fall back after a miss.

    Per frame:

    1. With a homography from the previous frame: ECC from it, moved by the tracker's
       prediction (the prior) when there is one, in a region around it, downscaled so the pad
       spans at most ``track_pad_px``. Done if valid.
    2. Otherwise (first frame, or a miss): acquisition in the region around the prior (or the
       last pose), then, if that fails too, in the full frame: markers first when the template
       has any (then refined by ECC), else the global search (rotation-invariant NCC, polar
       rotation, ECC; if that found nothing, the pad-coloured blobs of a colour frame, then
       the blobs of clipped highlights).
    3. After ``lost_search_after`` frames in a row without the pad, step 2 runs only on every
       ``lost_search_period``-th frame; the frames between are invalid without a search.

    Args:
        template_image: the pad, uint8 gray or BGR.
        params: backend parameters.
    """

    name = "auto"

    def __init__(self, template_image: np.ndarray, params: BackendParams | None = None) -> None:
        self.params = params or BackendParams()
        gray = to_gray(template_image)
        self.template_size_px = (int(gray.shape[1]), int(gray.shape[0]))
        self.global_search = GlobalBackend(template_image, self.params)
        self.direct = self.global_search.direct
        try:
            self.fiducial: FiducialBackend | None = FiducialBackend(gray, self.params)
        except ValueError:
            self.fiducial = None  # no markers in this pad: global acquisition only
        self._last_H: np.ndarray | None = None  # noqa: N815
        self._misses = 0  # frames in a row without the pad
        self._throttle_from: int | None = None  # the miss at which an overfilling pad was lost
        self._turns_checked_px: float | None = None  # the track's pad side at its last check

    def reset(self) -> None:
        """Forget the last homography: the next frame is a full acquisition."""
        self._last_H = None
        self._misses = 0
        self._throttle_from = None
        self._turns_checked_px = None

    @property
    def last_homography(self) -> np.ndarray | None:
        """The homography of the last valid frame, None after a miss."""
        return self._last_H

    @property
    def misses(self) -> int:
        """Frames in a row without the pad."""
        return self._misses

    def detect(self, image: np.ndarray, prior: Prior | None = None,
               sides_px: Sides | None = None,
               full_image: Callable[[], np.ndarray] | None = None) -> Detection:
        """Track from the last homography, else acquire (see the class docstring).

        Both only within ``sides_px`` when given: a track that leaves them is lost. With
        ``full_image``, ``image`` need only hold the pixels within :meth:`track_bounds` (a lens
        undistorts just those), and an acquisition takes ``full_image()`` instead.
        """
        gray = to_gray(image)
        last = self._last_H
        det = self.track(gray, prior, sides_px)
        if det is None or not det.valid:
            if self.search_due():
                whole = image if full_image is None else full_image()
                det = self.acquire(gray if full_image is None else to_gray(whole), prior, last,
                                   sides_px, whole if whole.ndim == 3 else None)
            else:
                det = Detection(False, f"lost for {self._misses} frames: searching every "
                                f"{self.search_period}th frame", backend=self.name)
        self.settle(det)
        return det

    def _track_start(self, prior: Prior | None) -> np.ndarray | None:
        """The homography a track starts from: the last one, moved by the prior; None: none."""
        if self._last_H is None or prior is None:
            return self._last_H
        return moved_by_prior(self._last_H, self.template_size_px, prior)

    def track_bounds(self, prior: Prior | None, image_w: int, image_h: int
                     ) -> tuple[int, int, int, int] | None:
        """The pixels the next :meth:`track` may read, (x0, y0, x1, y1); None: no track.

        The region ECC crops around the start quad (``roi_margin_frac`` of its side on each
        side) grown by ``TRACK_BOUNDS_SLACK`` of the side, for the regions around where ECC
        ends (the quarter-turn check's) and the polar check of a small pad.
        """
        H0 = self._track_start(prior)  # noqa: N806
        if H0 is None:
            return None
        region = SearchRegion.around(project(H0, template_points(*self.template_size_px))[:4],
                                     image_w, image_h,
                                     self.params.roi_margin_frac + TRACK_BOUNDS_SLACK, 32, 1e9)
        if region is None:
            return None
        return region.x0_px, region.y0_px, region.x1_px, region.y1_px

    def track(self, gray: np.ndarray, prior: Prior | None,
              sides_px: Sides | None = None) -> Detection | None:
        """Step 1: ECC from the last homography (moved by the prior); None without one.

        A miss while the last pad was larger than the frame's shorter side starts the
        lost-search throttle at once (see :class:`BackendParams`).
        """
        H0 = self._track_start(prior)  # noqa: N806
        if H0 is None:
            return None
        det = within_sides(self.direct.refine(gray, H0, "auto/direct",
                                              self.params.direct_min_correlation), sides_px)
        if det.valid:
            det = self._check_turns(gray, det, sides_px)
        if not det.valid and math.sqrt(_quad_area(project(
                self._last_H, template_points(*self.template_size_px))[:4])) > min(gray.shape):
            self._throttle_from = self._misses
            det.reason = f"{det.reason} (the pad was larger than the view)"
        return det

    def _check_turns(self, gray: np.ndarray, det: Detection, sides_px: Sides | None
                     ) -> Detection:
        """The track, or its pose turned by a quarter if that correlates clearly better.

        Run once the pad has grown ``turn_check_growth`` times since the last check (or the
        acquisition): see :class:`BackendParams`.
        """
        growth = self.params.turn_check_growth
        assert det.width_px is not None and det.height_px is not None
        side_px = math.sqrt(det.width_px * det.height_px)
        if growth <= 0:
            return det
        if self._turns_checked_px is None:
            self._turns_checked_px = side_px
            return det
        if side_px < growth * self._turns_checked_px:
            return det
        self._turns_checked_px = side_px
        assert det.homography is not None
        best = det
        for turns in (1, 2, 3):
            turned = within_sides(self.direct.refine(
                gray, det.homography @ _quarter_turn(self.template_size_px, turns),
                "auto/direct", self.params.direct_min_correlation), sides_px)
            if turned.valid and (turned.score or 0.0) > ((best.score or 0.0)
                                                         + self.params.turn_check_margin):
                best = turned
        return best

    def _throttle_start(self) -> int | None:
        """The miss from which searches are throttled (None: never)."""
        after = self.params.lost_search_after
        if after <= 0:
            return None
        return after if self._throttle_from is None else min(after, self._throttle_from)

    @property
    def throttled(self) -> bool:
        """Whether the lost-search throttle applies to the next miss."""
        start = self._throttle_start()
        return start is not None and self._misses >= start

    @property
    def search_period(self) -> int:
        """Frames between throttled searches: longer after a loss on a pad overfilling the view."""
        period = (self.params.lost_search_period if self._throttle_from is None
                  else self.params.overfill_search_period)
        return max(period, 1)

    def search_due(self) -> bool:
        """Step 3: whether this frame, after ``misses`` frames without the pad, gets a search."""
        start = self._throttle_start()
        if start is None or self._misses < start:
            return True
        return (self._misses - start) % self.search_period == 0

    def acquire(self, gray: np.ndarray, prior: Prior | None,
                last: np.ndarray | None, sides_px: Sides | None = None,
                colour: np.ndarray | None = None) -> Detection:
        """Step 2: acquisition around the prior (else ``last``), then in the full frame.

        ``colour``: the BGR frame ``gray`` is of, for the global search's colour blobs.

        It changes no tracking state (the last homography, the misses), so it may run on
        another thread while the caller goes on, as long as the caller does not track
        meanwhile (:class:`services.detector.background.BackgroundAcquisition`).
        """
        region, side = self._acquisition_region(gray, prior, last)
        det = self._acquire(gray, region, side, sides_px, colour)
        if not det.valid and region is not None:
            det = self._acquire(gray, None, None, sides_px, colour)  # the full frame
        return det

    def settle(self, det: Detection) -> None:
        """Take this frame's result: track from it next, or count a miss."""
        self._misses = 0 if det.valid else self._misses + 1
        self._last_H = det.homography if det.valid else None
        if not det.valid or det.backend != "auto/direct":
            self._turns_checked_px = None  # lost or acquired: the next track starts the count
        if det.valid:
            self._throttle_from = None

    def _acquisition_region(self, gray: np.ndarray, prior: Prior | None,
                            last: np.ndarray | None) -> tuple[SearchRegion | None, float | None]:
        """The region around the prior (else the last pose) and the pad side there [px]."""
        if prior is not None:
            corners = prior_corners(prior)
        elif last is not None:
            corners = project(last, template_points(*self.template_size_px))[:4]
        else:
            return None, None
        region = SearchRegion.around(corners, gray.shape[1], gray.shape[0],
                                     self.params.roi_margin_frac, self.params.roi_min_side_px,
                                     1e9)
        return region, math.sqrt(max(_quad_area(corners), 1.0))

    def _acquire(self, gray: np.ndarray, region: SearchRegion | None,
                 side_px: float | None, sides_px: Sides | None,
                 colour: np.ndarray | None = None) -> Detection:
        if self.fiducial is not None:
            det = within_sides(self.fiducial.search(gray, region, "auto/fiducial"), sides_px)
            if det.valid:
                return det
        sizes = None if side_px is None else (0.6 * side_px, 1.6 * side_px)
        return self.global_search.search(gray, region, _both(sizes, sides_px), "auto/global",
                                         colour)


def make_backend(name: str, template_image: np.ndarray,
                 params: BackendParams | None = None) -> Backend:
    """Build the backend called ``name`` for this template.

    Raises:
        ValueError: for an unknown name, bad parameters, or a template the backend cannot use
            (no features, no marker of the configured dictionary / ids).
    """
    builders = {"feature": FeatureBackend, "direct": DirectBackend, "global": GlobalBackend,
                "fiducial": FiducialBackend, "auto": AutoBackend}
    if name not in builders:
        raise ValueError(f"unknown detector backend {name!r}; expected one of {BACKEND_NAMES}")
    return builders[name](square_template(template_image), params)


MAX_TEMPLATE_SIDE_PX = 1024  # [px] a larger pad image is downscaled before anything uses it


def square_template(image: np.ndarray) -> np.ndarray:
    """The pad image as a square (the pad is one), at most ``MAX_TEMPLATE_SIDE_PX`` a side.

    The sim draws any pad image onto its square pad, and a printed pad is square: a 512x600
    photo or a 4:1 logo is seen square. The global search hypothesises similarities of the
    template, so a non-square template would be hypothesised with the wrong shape (a 600x512
    photo was once "found" 222 px from its true corners at 3.5 m). No backend uses more than
    1024 px of the pad (ECC at most ``direct_max_template_px``; a 640x480 camera sees the pad
    that large only when it overfills the view), but building one from a 2400 px photo raised
    the detector's peak RSS by 34 MB.
    """
    h, w = image.shape[:2]
    side = min(max(h, w), MAX_TEMPLATE_SIDE_PX)
    if h == w == side:
        return image
    smaller = side < max(h, w)
    return cv2.resize(image, (side, side),
                      interpolation=cv2.INTER_AREA if smaller else cv2.INTER_CUBIC)
