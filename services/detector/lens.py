"""The frame's lens: detect on the pinhole image, answer in the frame's own pixels.

A homography maps the flat pad into a pinhole image only. A frame carries its lens distortion in
``Frame.intrinsics.distortion`` (OpenCV's radial-tangential coefficients); on such a frame the
backends run on the undistorted image (one ``cv2.remap`` through maps built once per camera),
the tracker's prior is moved into it, and the detection's corners and centre are moved back.
The observation keeps the frame's pixels, as before, so the tracker, the controller, the truth
and the overlays are unchanged.

Why: the default scenario's mild barrel distortion (k1 = -0.03 on a 115 deg lens) bends a pad
that fills the view by tens of pixels; fitted with a homography in the distorted image, the
tracked quad of the fiducial pad drifted from 5 px at 330 px to 130 px at 600 px off the truth
in the last half metre (measured, ``padland eval landing --pad services/assets/pad_fiducial.png``).
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np

from schemas import CameraIntrinsics
from services.detector.backends import Prior
from services.detector.detector import Detection, to_gray
from services.detector.geometry import observation_from_corners

UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
SLOPE_STEP = 1e-3  # [normalised radius] the step the model's slope at the corners is taken over
PRIOR_STEP_PX = 4.0  # [px] the step the lens's local magnification at the prior is taken over


class Lens:
    """Undistortion of one camera's frames and the point maps both ways.

    Args:
        intrinsics: the frames' intrinsics, with a non-empty ``distortion``.
        width_px, height_px: the frames' size.
    """

    def __init__(self, intrinsics: CameraIntrinsics, width_px: int, height_px: int) -> None:
        k = intrinsics
        self.key = (k, width_px, height_px)
        self._k = np.array([[k.fx_px, 0.0, k.cx_px], [0.0, k.fy_px, k.cy_px], [0.0, 0.0, 1.0]])
        self._dist = np.asarray(k.distortion, np.float64)
        # The pinhole camera's focal length is scaled so that the middles of the frame's edges
        # map onto the pinhole image's edges along one axis and beyond them along the other.
        # For a barrel lens (the sim's; checked in tests/test_detector_lens.py) no pixel of it
        # then lies outside the frame (black there made ECC fail on a black-and-white pad), and
        # it sees the frame's whole height (the 480 px side a pad overfills first).
        # With the frame's own focal length, a barrel lens's pinhole image is a crop: the pad
        # left it, and was lost, before the controller's overfill landing could act (measured:
        # 3 retries in every default landing).
        mids = np.array([[0.0, k.cy_px], [width_px - 1.0, k.cy_px], [k.cx_px, 0.0],
                         [k.cx_px, height_px - 1.0]])
        rays = cv2.undistortPoints(mids.reshape(-1, 1, 2), self._k, self._dist,
                                   criteria=UNDISTORT_CRITERIA).reshape(-1, 2)
        reach = np.array([k.cx_px, width_px - 1.0 - k.cx_px, k.cy_px, height_px - 1.0 - k.cy_px])
        focal = np.array([k.fx_px, k.fx_px, k.fy_px, k.fy_px])
        along = np.abs(np.concatenate([rays[:2, 0], rays[2:, 1]]))
        self.scale = float(np.max(reach / (focal * np.maximum(along, 1e-9))))
        self._p = self._k.copy()
        self._p[0, 0] *= self.scale
        self._p[1, 1] *= self.scale
        # The largest ray radius the model is used at: the frame's corners' (see to_frame).
        frame_corners = np.array([[0.0, 0.0], [width_px - 1.0, 0.0], [0.0, height_px - 1.0],
                                  [width_px - 1.0, height_px - 1.0]]).reshape(-1, 1, 2)
        corner_rays = cv2.undistortPoints(frame_corners, self._k, self._dist,
                                          criteria=UNDISTORT_CRITERIA).reshape(-1, 2)
        self._r_max = float(np.hypot(corner_rays[:, 0], corner_rays[:, 1]).max())
        # Fixed-point maps: the fastest remap.
        self._map1, self._map2 = cv2.initUndistortRectifyMap(
            self._k, self._dist, None, self._p, (width_px, height_px), cv2.CV_16SC2)
        self._within: np.ndarray | None = None  # undistort_within's buffer
        # The last detection's (width, height, theta) in frame and in pinhole pixels.
        self._last: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None

    def undistort(self, image: np.ndarray) -> np.ndarray:
        """The pinhole image of ``image``, a new array (a background search may hold the last)."""
        return cv2.remap(image, self._map1, self._map2, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT)

    def undistort_within(self, image: np.ndarray, bounds: tuple[int, int, int, int]
                         ) -> np.ndarray:
        """The pinhole image of ``image`` within ``bounds`` (x0, y0, x1, y1), black elsewhere.

        The lens's own buffer, valid until the next call: only a track, which reads within
        the bounds and keeps nothing, may use it. A track's bounds are a small part of the
        frame (measured: 0.18 ms for 200x200 px against 1.3 ms for 640x480).
        """
        x0, y0, x1, y1 = bounds
        if self._within is None or self._within.shape != image.shape[:2]:
            self._within = np.zeros(image.shape[:2], np.uint8)
        else:
            self._within.fill(0)
        cv2.remap(image, self._map1[y0:y1, x0:x1], self._map2[y0:y1, x0:x1], cv2.INTER_LINEAR,
                  dst=self._within[y0:y1, x0:x1], borderMode=cv2.BORDER_CONSTANT)
        return self._within

    def to_pinhole(self, points_px: np.ndarray) -> np.ndarray:
        """Frame pixels -> pinhole pixels, shape (N, 2)."""
        pts = np.asarray(points_px, np.float64).reshape(-1, 1, 2)
        # Iterated to convergence: OpenCV's default 5 iterations leave 0.2 px near the corners.
        return cv2.undistortPoints(pts, self._k, self._dist, R=None, P=self._p,
                                   criteria=UNDISTORT_CRITERIA).reshape(-1, 2)

    def to_frame(self, points_px: np.ndarray) -> np.ndarray:
        """Pinhole pixels -> frame pixels, shape (N, 2).

        Beyond the frame's corners the lens model is continued along each ray by its slope
        there: a barrel model folds back (its radius peaks at 2.2 at k1 = -0.03), and mapped
        through it the corners of a pad larger than the view came back inside the frame, so
        the controller saw the whole pad in view and never took its overfill landing.
        """
        pts = np.asarray(points_px, np.float64).reshape(-1, 2)
        rays = np.column_stack([(pts[:, 0] - self._p[0, 2]) / self._p[0, 0],
                                (pts[:, 1] - self._p[1, 2]) / self._p[1, 1]])
        out = self._project(rays)
        radius = np.hypot(rays[:, 0], rays[:, 1])
        far = radius > self._r_max
        if np.any(far):
            unit = rays[far] / radius[far, None]
            edge = self._project(unit * self._r_max)
            slope = (edge - self._project(unit * (self._r_max - SLOPE_STEP))) / SLOPE_STEP
            out[far] = edge + slope * (radius[far] - self._r_max)[:, None]
        return out

    def _project(self, rays: np.ndarray) -> np.ndarray:
        """Normalised pinhole rays (x, y) -> frame pixels through the lens model."""
        xyz = np.column_stack([rays, np.ones(len(rays))])
        out, _ = cv2.projectPoints(xyz, np.zeros(3), np.zeros(3), self._k, self._dist)
        return out.reshape(-1, 2)

    def sides(self, sides_px: tuple[float, float] | None) -> tuple[float, float] | None:
        """The pad sides the height allows (pinhole at the frame's focal length) in this image."""
        return None if sides_px is None else (sides_px[0] * self.scale, sides_px[1] * self.scale)

    def prior(self, prior: Prior | None) -> Prior | None:
        """The tracker's prediction (frame pixels) in the pinhole image.

        The centre is mapped exactly. The sizes and the angle are the last detection's in the
        pinhole image, changed as the prediction changes them in the frame: a large pad's
        frame-pixel size is its pinhole size shrunk by the barrel (634 px against 790 px near
        touchdown, measured), and its corners lie where the lens model has no inverse (beyond
        its fold, normalised radius 2.2 at k1 = -0.03). Before any detection, the lens's local
        magnification at the centre scales the sizes.
        """
        if prior is None:
            return None
        c = np.asarray(prior.centroid_px, np.float64)
        d = PRIOR_STEP_PX
        p = self.to_pinhole(np.array([c, c + (d, 0.0), c + (0.0, d)]))
        centre = (float(p[0, 0]), float(p[0, 1]))
        if self._last is not None:
            (w_f, h_f, th_f), (w_p, h_p, th_p) = self._last
            return Prior(centre, w_p * prior.width_px / w_f, h_p * prior.height_px / h_f,
                         th_p + prior.theta_rad - th_f, prior.homography)
        scale = math.sqrt(abs(float(np.linalg.det(np.column_stack([p[1] - p[0], p[2] - p[0]])))))
        scale /= d
        return Prior(centre, prior.width_px * scale, prior.height_px * scale, prior.theta_rad,
                     prior.homography)

    def detection(self, det: Detection) -> Detection:
        """A pinhole-image detection in the frame's pixels (its homography stays pinhole)."""
        if not det.valid or det.corners_px is None or det.centroid_px is None:
            return det
        corners = self.to_frame(det.corners_px)
        centre = self.to_frame(np.asarray(det.centroid_px, np.float64)[None])[0]
        (cx, cy, w, h, theta) = _observation(corners, centre)
        if det.width_px and det.height_px and w > 0 and h > 0:
            self._last = ((w, h, theta), (float(det.width_px), float(det.height_px),
                                          float(det.theta_rad or 0.0)))
        return replace(det, corners_px=corners, centroid_px=np.array([cx, cy]), width_px=w,
                       height_px=h, theta_rad=theta)


def _observation(corners: np.ndarray, centre: np.ndarray | None = None
                 ) -> tuple[float, float, float, float, float]:
    c, w, h, theta = observation_from_corners(corners, centre)
    return float(c[0]), float(c[1]), float(w), float(h), float(theta)


class Lenses:
    """The lens of the frames seen last (one camera per detector): built once, reused."""

    def __init__(self) -> None:
        self._lens: Lens | None = None

    def of(self, intrinsics: CameraIntrinsics, width_px: int, height_px: int) -> Lens | None:
        """The lens for frames of these intrinsics and size; None for an undistorted camera."""
        if not any(intrinsics.distortion):
            return None
        if self._lens is None or self._lens.key != (intrinsics, width_px, height_px):
            self._lens = Lens(intrinsics, width_px, height_px)
        return self._lens


def detect_frame(backend: object, lenses: Lenses, image: np.ndarray,
                 intrinsics: CameraIntrinsics, prior: Prior | None,
                 sides_px: tuple[float, float] | None) -> Detection:
    """``backend.detect`` on the frame's pinhole image, answered in the frame's pixels."""
    h, w = image.shape[:2]
    lens = lenses.of(intrinsics, w, h)
    if lens is None:
        return backend.detect(image, prior, sides_px)  # type: ignore[attr-defined]
    # Gray first: every backend works on gray, and the remap costs a third less on one channel.
    # ``auto``'s acquisitions also look for the pad's colours: they get the colour frame.
    gray = to_gray(image)
    pinhole_prior, sides = lens.prior(prior), lens.sides(sides_px)
    track_bounds = getattr(backend, "track_bounds", None)
    bounds = None if track_bounds is None else track_bounds(pinhole_prior, w, h)
    whole = gray if track_bounds is None else image
    if bounds is None:
        det = backend.detect(lens.undistort(whole), pinhole_prior, sides)  # type: ignore[attr-defined]
    else:
        # A track reads only near the pad: undistort just there (the whole frame if it needs
        # an acquisition).
        det = backend.detect(lens.undistort_within(gray, bounds), pinhole_prior,  # type: ignore[attr-defined]
                             sides, full_image=lambda: lens.undistort(whole))
    return lens.detection(det)
