"""Observation geometry from a homography (paper section III-B, eq. 2): pure numpy.

Image frame: origin top-left, x right, y down [px]. Angles are measured with ``atan2(dy, dx)``
in that frame, so a positive angle turns the image x-axis towards the image y-axis (clockwise as
seen on screen). The template's corners are ordered TL, TR, BR, BL (of the template).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.angles import fold_angle


@dataclass(frozen=True)
class PlausibilityLimits:
    """Limits on a detected quad beyond which it is rejected.

    Attributes:
        min_area_frac: smallest quad area as a fraction of the image area.
        max_area_frac: largest quad area as a fraction of the image area (at low altitude the
            pad legitimately overflows the frame, hence well above 1).
        max_aspect: largest O_w/O_h or O_h/O_w.
        min_interior_angle_deg: smallest interior angle of the quad [deg]. A downward camera
            sees the square pad with corners near 90 deg; a square foreshortened by 2 at 45 deg
            has 53 deg, a 45 deg shear 45 deg (a homography that fits the matches but not a
            view of the pad, with an arbitrary theta).
    """

    min_area_frac: float = 0.0005
    max_area_frac: float = 16.0
    max_aspect: float = 3.0
    min_interior_angle_deg: float = 50.0


@dataclass(frozen=True)
class SearchRegion:
    """A region of an image searched at a scale: the crop [x0, x1) x [y0, y1), resized by scale.

    Work pixels map to image pixels (pixel-centre convention) by
    ``x_img = (x_work + 0.5) / scale - 0.5 + x0`` (same for y).

    Attributes:
        x0_px, y0_px, x1_px, y1_px: the crop in image px (x1, y1 exclusive).
        scale: work px per image px, in (0, 1].
    """

    x0_px: int
    y0_px: int
    x1_px: int
    y1_px: int
    scale: float = 1.0

    @classmethod
    def full(cls, image_w: int, image_h: int, scale: float = 1.0) -> SearchRegion:
        """The whole image."""
        return cls(0, 0, int(image_w), int(image_h), scale)

    @classmethod
    def around(cls, points_px: np.ndarray, image_w: int, image_h: int, margin_frac: float,
               min_side_px: int, max_pad_px: float) -> SearchRegion | None:
        """The bounding box of ``points_px`` grown by ``margin_frac`` of its size on each side.

        Args:
            points_px: shape (N, 2) [px], e.g. the predicted pad corners.
            image_w: image width [px].
            image_h: image height [px].
            margin_frac: margin on each side, fraction of the box's larger side.
            min_side_px: smallest side of the region [px] (before clipping to the image).
            max_pad_px: the scale is chosen so the box's larger side is at most this [px].

        Returns:
            The region clipped to the image, or None if it does not overlap the image or the
            points are not finite.
        """
        pts = np.asarray(points_px, dtype=np.float64)
        if not np.all(np.isfinite(pts)):
            return None
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        side = float(max(hi - lo))
        grow = max(margin_frac * side, 0.5 * (min_side_px - side), 0.0)
        x0 = max(int(math.floor(lo[0] - grow)), 0)
        y0 = max(int(math.floor(lo[1] - grow)), 0)
        x1 = min(int(math.ceil(hi[0] + grow)) + 1, int(image_w))
        y1 = min(int(math.ceil(hi[1] + grow)) + 1, int(image_h))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        scale = min(1.0, max_pad_px / max(side, 1.0))
        return cls(x0, y0, x1, y1, scale)

    def to_image(self) -> np.ndarray:
        """A, shape (3, 3): image px = A @ work px (homogeneous)."""
        k = 1.0 / self.scale
        return np.array([[k, 0.0, 0.5 * k - 0.5 + self.x0_px],
                         [0.0, k, 0.5 * k - 0.5 + self.y0_px], [0.0, 0.0, 1.0]])

    def points_to_image(self, pts_work: np.ndarray) -> np.ndarray:
        """Work px -> image px, shape (N, 2)."""
        k = 1.0 / self.scale
        return (np.asarray(pts_work, dtype=np.float64) + 0.5) * k - 0.5 + (self.x0_px,
                                                                              self.y0_px)


def template_points(w_px: float, h_px: float) -> np.ndarray:
    """The template's corners and centre in template pixels, pixel-centre convention.

    OpenCV (keypoints, ``warpPerspective``, ``findTransformECC``) and the sim's renderer put
    pixel centres at integer coordinates: texel (0, 0) covers [-0.5, 0.5]^2, so the image's outer
    edge, and the pad's corners, are at -0.5 and w - 0.5 (the renderer maps texel i's centre to
    (i + 0.5) / w of the pad's side).

    Args:
        w_px: template width [px].
        h_px: template height [px].

    Returns:
        Shape (5, 2): TL (-0.5, -0.5), TR (w - 0.5, -0.5), BR (w - 0.5, h - 0.5),
        BL (-0.5, h - 0.5), centre ((w - 1) / 2, (h - 1) / 2).
    """
    x1, y1 = w_px - 0.5, h_px - 0.5
    return np.array(
        [[-0.5, -0.5], [x1, -0.5], [x1, y1], [-0.5, y1], [(w_px - 1) / 2.0, (h_px - 1) / 2.0]],
        dtype=np.float64,
    )


def project(H: np.ndarray, points: np.ndarray) -> np.ndarray:  # noqa: N803 (paper's H)
    """Map points through a homography, eq. (2): [x', y', 1]' ~ H [x, y, 1]'.

    Args:
        H: homography, shape (3, 3), template -> image.
        points: shape (N, 2) [px].

    Returns:
        Shape (N, 2) [px]; rows whose projective scale is 0 (points at infinity) are inf/nan.
    """
    pts = np.asarray(points, dtype=np.float64)
    # [x', y', w']' = H [x, y, 1]'
    xyw = pts @ H[:, :2].T + H[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return xyw[:, :2] / xyw[:, 2:3]


def wrap_angle_diff(a_rad: float | np.ndarray, b_rad: float | np.ndarray) -> float | np.ndarray:
    """Smallest signed difference ``a - b`` of two square-pad orientations (period pi/2).

    Args:
        a_rad: angle(s) [rad].
        b_rad: angle(s) [rad].

    Returns:
        ``a - b`` folded into [-pi/4, pi/4) [rad].
    """
    return fold_angle(np.asarray(a_rad, dtype=np.float64) - np.asarray(b_rad, dtype=np.float64))


def _diagonal_intersection(corners: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals TL-BR and TR-BL, shape (2,); nan if they are parallel."""
    tl, tr, br, bl = corners
    d1 = br - tl
    d2 = bl - tr
    denom = d1[0] * d2[1] - d1[1] * d2[0]
    if denom == 0.0:
        return np.full(2, np.nan)
    # tl + t d1 = tr + u d2, solved for t by Cramer's rule
    r = tr - tl
    t = (r[0] * d2[1] - r[1] * d2[0]) / denom
    return tl + t * d1


def observation_from_corners(
    corners: np.ndarray, centre_px: np.ndarray | None = None
) -> tuple[np.ndarray, float, float, float]:
    """The paper's observation [x_c, y_c, O_w, O_h, theta] from the projected template corners.

    O_w is the mean length of the edges TL->TR and BL->BR, O_h the mean of TL->BL and TR->BR,
    so O_w = O_h when the square pad is seen square-on (the eq. 15 condition).

    The centroid is the projected template centre. A homography maps lines to lines, so the
    image of the template centre (the intersection of the template's diagonals) is exactly the
    intersection of the projected quad's diagonals; that is what is computed when ``centre_px``
    is None. Pass ``project(H, centre)`` instead to use the homography directly (same value up
    to rounding).

    theta is the orientation of the template's x-axis relative to the image x-axis, folded for
    the pad's four-fold symmetry: each edge direction phi_i (TL->TR and BL->BR at phi, TL->BL
    and TR->BR at phi + pi/2) is multiplied by 4, which makes all four agree, and averaged:
    theta = atan2(sum sin 4 phi_i, sum cos 4 phi_i) / 4, then wrapped into [-pi/4, pi/4). It is
    continuous as the pad turns, except for the single wrap at +-45 deg, where both values
    describe the same pose of a square.

    Args:
        corners: shape (4, 2), TL, TR, BR, BL of the template in the image [px].
        centre_px: shape (2,), the projected template centre [px], or None (see above).

    Returns:
        (centroid_px shape (2,), width_px, height_px, theta_rad).
    """
    c = np.asarray(corners, dtype=np.float64)
    # Edges TL->TR, BL->BR (along template x) and TL->BL, TR->BR (along template y).
    edges = c[[1, 2, 3, 2]] - c[[0, 3, 0, 1]]
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    width_px = float(0.5 * (lengths[0] + lengths[1]))
    height_px = float(0.5 * (lengths[2] + lengths[3]))
    phi = np.arctan2(edges[:, 1], edges[:, 0])
    theta = math.atan2(float(np.sin(4.0 * phi).sum()), float(np.cos(4.0 * phi).sum())) / 4.0
    theta_rad = float(fold_angle(theta))
    if centre_px is None:
        centroid = _diagonal_intersection(c)
    else:
        centroid = np.asarray(centre_px, dtype=np.float64).reshape(2)
    return centroid, width_px, height_px, theta_rad


def plausibility(
    corners: np.ndarray,
    image_w: int,
    image_h: int,
    limits: PlausibilityLimits = PlausibilityLimits(),  # noqa: B008 (frozen, immutable)
) -> str:
    """Whether a projected template quad can be a real view of the pad.

    Rejects non-finite corners, self-crossing and non-convex quads, mirrored quads (corner order
    turning the other way than the template's TL, TR, BR, BL), and quads whose area or aspect
    ratio is outside ``limits``.

    Args:
        corners: shape (4, 2), TL, TR, BR, BL of the template in the image [px].
        image_w: image width [px].
        image_h: image height [px].
        limits: the limits.

    Returns:
        "" if plausible, else a short reason.
    """
    c = np.asarray(corners, dtype=np.float64)
    if c.shape != (4, 2) or not np.all(np.isfinite(c)):
        return "non-finite corners"
    edges = np.roll(c, -1, axis=0) - c
    nxt = np.roll(edges, -1, axis=0)
    # z-component of edge_i x edge_{i+1}: > 0 turns like the template (x right, y down).
    turns = edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]
    positive = int(np.count_nonzero(turns > 0.0))
    negative = int(np.count_nonzero(turns < 0.0))
    if positive + negative < 4:
        return "degenerate quad"
    if positive == 2:
        return "self-crossing quad"
    if positive in (1, 3):
        return "non-convex quad"
    if negative == 4:
        return "mirrored quad"
    # Shoelace formula: area of the (convex, counter-mirrored) quad.
    area_px2 = 0.5 * float(np.sum(c[:, 0] * np.roll(c[:, 1], -1) - c[:, 1] * np.roll(c[:, 0], -1)))
    image_area_px2 = float(image_w) * float(image_h)
    if area_px2 < limits.min_area_frac * image_area_px2:
        return f"tiny area ({area_px2 / image_area_px2:.2g} of the image)"
    if area_px2 > limits.max_area_frac * image_area_px2:
        return f"huge area ({area_px2 / image_area_px2:.2g} of the image)"
    _, width_px, height_px, _ = observation_from_corners(c, centre_px=c[0])
    aspect = max(width_px / height_px, height_px / width_px)
    if aspect > limits.max_aspect:
        return f"aspect ratio {aspect:.1f} (max {limits.max_aspect:g})"
    # Interior angle at corner i, between the edges to its neighbours (convex: all < 180 deg).
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    prev = np.roll(edges, 1, axis=0)
    cos_in = -(prev * edges).sum(axis=1) / (np.roll(lengths, 1) * lengths)
    smallest_deg = math.degrees(math.acos(float(np.clip(cos_in, -1.0, 1.0).max())))
    if smallest_deg < limits.min_interior_angle_deg:
        return (f"sheared quad (interior angle {smallest_deg:.0f} deg, min "
                f"{limits.min_interior_angle_deg:g})")
    return ""
