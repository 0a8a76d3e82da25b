"""Feature matching between the pad template and a camera frame (paper section III-A, eq. 1).

SIFT descriptors are compared with the L2 (Euclidean) norm by default, the norm SIFT's
descriptor normalisation is designed for (Lowe 2004, where the 0.75-0.8 ratio test was tuned)
and the one OpenCV's brute-force matcher vectorises best. The paper (section V-A) matched SIFT
and SURF with the Manhattan (L1) distance: ``norm="l1"`` selects it. ORB's binary descriptors
are compared with the Hamming norm.

Matching is brute force (``cv2.BFMatcher``) by default, k = 2 nearest neighbours of every
template feature among the frame's, then Lowe's ratio test; ``matcher="flann"`` selects FLANN
(KD-tree for SIFT, LSH for ORB). Measured on a 640x480 frame with ~1800 SIFT features against
the 627 of the default pad (2-core machine): BF 14 ms, FLANN (KD-tree, 5 trees, 50 checks)
22 ms; for ORB (1500 vs 1500) BF 12 ms, FLANN-LSH 10 ms. BF is the default for both: it is the
faster for SIFT, close for ORB, and exact and deterministic (FLANN is approximate). FLANN's
KD-tree is L2 only, so L1 is brute force.
"""

from __future__ import annotations

import cv2
import numpy as np

METHODS = ("sift", "orb")
NORMS = ("l2", "l1")  # SIFT descriptor distance (ORB always uses Hamming)
MATCHERS = ("bf", "flann")
ORB_DEFAULT_FEATURES = 1500  # ORB needs a cap; used when max_features is 0
# Template scales whose features are matched (each with its own ratio test, so that one
# feature seen at two scales does not fail the test against itself). ORB's 8-level pyramid
# spans only 1.2**7 = 3.6x, so without the smaller copies of the 512 px template it loses the
# pad below ~150 px; SIFT's octaves cover the whole range from one copy.
DEFAULT_TEMPLATE_SCALES = {"sift": (1.0,), "orb": (1.0, 0.3, 0.12)}
_ORB_MARGIN_PX = 32  # [px] grey margin around ORB template copies (edge threshold 31 px)


# SIFT's default is 0.04; on the sim's textured ground that yields ~7000 keypoints per 640x480
# frame at 4 m (extraction ~200 ms on a slow core) against ~300 at 0.08 (~50 ms), with the same
# pad detections (measured: tests/test_detector_core.py and the lead's sweep in the issue note).
SIFT_CONTRAST_THRESHOLD = 0.08


class FeatureMatcher:
    """Matches a fixed template against frames.

    The template's keypoints and descriptors are computed once, at construction.

    Args:
        template_gray: the template, uint8, shape (h, w).
        method: "sift" or "orb".
        ratio: Lowe ratio: a match is kept when its distance is below ``ratio`` times the
            distance of the second-best candidate.
        max_features: most features per image (0: unlimited for SIFT, 1500 for ORB).
        template_scales: scales of the template copies whose features are matched, each in
            (0, 1]; None for the method's default (DEFAULT_TEMPLATE_SCALES).
        contrast_threshold: SIFT's minimum DoG contrast for a keypoint (ignored by ORB). Higher
            values drop the many weak keypoints of textured ground (grass, asphalt), which cost
            extraction and matching time, while the pad's high-contrast keypoints remain.
        norm: SIFT descriptor distance, "l2" or "l1" (the paper's Manhattan distance).
        matcher: "bf" (brute force, exact) or "flann" (approximate; SIFT with L2 only).

    Raises:
        ValueError: on an unknown method, norm or matcher, FLANN with L1, a ratio outside
            (0, 1], a negative max_features, a template that is not a 2-D uint8 image, or a
            template without features.
    """

    def __init__(
        self,
        template_gray: np.ndarray,
        method: str = "sift",
        ratio: float = 0.75,
        max_features: int = 0,
        template_scales: tuple[float, ...] | None = None,
        contrast_threshold: float = SIFT_CONTRAST_THRESHOLD,
        norm: str = "l2",
        matcher: str = "bf",
    ) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown feature method {method!r}; expected one of {METHODS}")
        if not 0.0 < ratio <= 1.0:
            raise ValueError(f"ratio must be in (0, 1], got {ratio!r}")
        if max_features < 0:
            raise ValueError(f"max_features must be >= 0, got {max_features!r}")
        if template_gray.ndim != 2 or template_gray.dtype != np.uint8:
            raise ValueError(
                f"template must be uint8 HxW, got {template_gray.dtype} {template_gray.shape}"
            )
        if norm not in NORMS:
            raise ValueError(f"unknown descriptor norm {norm!r}; expected one of {NORMS}")
        if matcher not in MATCHERS:
            raise ValueError(f"unknown matcher {matcher!r}; expected one of {MATCHERS}")
        if matcher == "flann" and method == "sift" and norm == "l1":
            raise ValueError("FLANN's KD-tree matches SIFT with L2 only; use matcher='bf' for L1")
        self.method = method
        self.ratio = ratio
        if method == "sift":
            self._detector = cv2.SIFT_create(nfeatures=max_features,
                                             contrastThreshold=contrast_threshold)
            if matcher == "flann":
                self._matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 5},
                                                      {"checks": 50})
            else:
                self._matcher = cv2.BFMatcher(cv2.NORM_L1 if norm == "l1" else cv2.NORM_L2)
        else:
            self._detector = cv2.ORB_create(nfeatures=max_features or ORB_DEFAULT_FEATURES)
            if matcher == "flann":
                self._matcher = cv2.FlannBasedMatcher(
                    {"algorithm": 6, "table_number": 6, "key_size": 12, "multi_probe_level": 1},
                    {"checks": 50})
            else:
                self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        scales = template_scales if template_scales is not None else DEFAULT_TEMPLATE_SCALES[method]
        if not scales or any(not 0.0 < k <= 1.0 for k in scales):
            raise ValueError(f"template_scales must be non-empty, each in (0, 1], got {scales!r}")
        # One (descriptors, keypoint positions in full-template px) pair per template scale.
        self._levels: list[tuple[np.ndarray, np.ndarray]] = []
        h, w = template_gray.shape
        for k in scales:
            level = template_gray if k == 1.0 else cv2.resize(
                template_gray, (max(1, round(w * k)), max(1, round(h * k))),
                interpolation=cv2.INTER_AREA,
            )
            # ORB ignores features within 31 px of the image edge: pad the copy with grey.
            margin_px = _ORB_MARGIN_PX if method == "orb" else 0
            if margin_px:
                level = cv2.copyMakeBorder(
                    level, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT,
                    value=128,
                )
            keypoints, desc = self._detector.detectAndCompute(level, None)
            if desc is None or len(keypoints) < 2:
                continue
            # Back to full-template px (pixel centres: x_full + 0.5 = (x_copy + 0.5) / k).
            pts = (cv2.KeyPoint_convert(keypoints).reshape(-1, 2) - margin_px + 0.5) / k - 0.5
            self._levels.append((desc, pts.astype(np.float32)))
        if not self._levels:
            raise ValueError(f"the template has too few {method} features")

    @property
    def template_feature_count(self) -> int:
        """Number of template features."""
        return sum(int(pts.shape[0]) for _, pts in self._levels)

    def match(self, gray_image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Match the template against a frame.

        Args:
            gray_image: the frame, uint8, shape (H, W).

        Returns:
            (template_pts, scene_pts), each float32 shape (N, 2) [px], row i a correspondence
            that passed the ratio test; N may be 0.
        """
        keypoints, desc = self._detector.detectAndCompute(gray_image, None)
        empty = np.empty((0, 2), dtype=np.float32)
        if desc is None or len(keypoints) < 2:
            return empty, empty
        scene_pts = cv2.KeyPoint_convert(keypoints).reshape(-1, 2)
        tpl_out, scene_out = [], []
        for tpl_desc, tpl_pts in self._levels:
            pairs = self._matcher.knnMatch(tpl_desc, desc, k=2)
            # One entry per template feature (hundreds): the DMatch objects are read in Python.
            good = np.array(
                [(p[0].queryIdx, p[0].trainIdx) for p in pairs
                 if len(p) == 2 and p[0].distance < self.ratio * p[1].distance],
                dtype=np.intp,
            ).reshape(-1, 2)
            tpl_out.append(tpl_pts[good[:, 0]])
            scene_out.append(scene_pts[good[:, 1]])
        if len(tpl_out) == 1:
            return tpl_out[0], scene_out[0]
        return np.concatenate(tpl_out), np.concatenate(scene_out)
