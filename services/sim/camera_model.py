"""Synthetic downward camera: pinhole projection of the ground plane and an OpenCV renderer.

Pure core: numbers and arrays in, numbers and arrays out (no Zenoh, no settings, no I/O).

Conventions (shared with the controller, see ``/work/shared`` and :mod:`services.sim`):

* Vehicle: PX4 local NED [m], yaw ``psi`` from north towards east [rad]. The camera looks straight
  down from the vehicle centre; body tilt is ignored.
* Image: origin top-left, x right, y down [px]. The mounting says which body axis each image axis
  points along (``image_x_axis``, ``image_y_axis`` in {"forward", "back", "left", "right"}). With
  the default (x right, y back) a ground point at body offset (forward f, right r) seen from
  height h is at ``(cx + fx*r/h, cy - fy*f/h)``.
* Pad texture: column axis -> the pad's own x axis, along NED bearing ``psi_pad``; row axis (down)
  -> bearing ``psi_pad + 90 deg`` (a rotation, not a mirror). The texture covers the pad square
  exactly, pixel i spanning [i, i+1) / width of the side.

Because the camera looks straight down on a flat ground, ground plane -> image is an affine map;
the renderer warps the ground and the pad each with one such map (``cv2.warpAffine``), choosing
a pre-filtered texture level (mipmap) so that minified textures do not alias.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from schemas import CameraIntrinsics
from schemas.angles import fold_angle

DEFAULT_WIDTH_PX = 640  # [px] the original Gazebo camera
DEFAULT_HEIGHT_PX = 480  # [px]
DEFAULT_HFOV_RAD = 2.0  # [rad] horizontal field of view of the original Gazebo camera
MIN_HEIGHT_M = 0.05  # [m] camera height used when the vehicle is on (or below) the ground
MAX_ABS_PX = 1e6  # [px] projections beyond this are not reported (schemas.Pixel range)
GROUND_TILE_PX = 1024  # [px] side of the periodic ground texture tile
GROUND_M_PER_PX = 0.02  # [m/px] ground texture resolution (tile = 20.48 m, repeated)
GROUND_CONTRAST = 22.0  # [grey levels] standard deviation of the ground texture
MIP_MAX_MINIFICATION = 1.5  # [texture px / image px] above it, use a coarser texture level

AXES_FR: dict[str, tuple[float, float]] = {
    "forward": (1.0, 0.0),
    "back": (-1.0, 0.0),
    "right": (0.0, 1.0),
    "left": (0.0, -1.0),
}
"""Unit vector of each mounting name in body (forward, right) coordinates."""


@dataclass(frozen=True)
class Mounting:
    """Which body axis the image x and y axes point along.

    Raises:
        ValueError: if an axis name is unknown or the two axes are not perpendicular.
    """

    image_x_axis: str = "right"
    image_y_axis: str = "back"

    def __post_init__(self) -> None:
        for name in (self.image_x_axis, self.image_y_axis):
            if name not in AXES_FR:
                raise ValueError(f"camera axis {name!r} is not one of {sorted(AXES_FR)}")
        ax, ay = AXES_FR[self.image_x_axis], AXES_FR[self.image_y_axis]
        if abs(ax[0] * ay[0] + ax[1] * ay[1]) > 0.5:
            raise ValueError(f"image_x_axis={self.image_x_axis!r} and image_y_axis="
                             f"{self.image_y_axis!r} must be perpendicular body axes")

    def matrix(self) -> np.ndarray:
        """M, shape (2, 2): [image x; image y] direction = M @ [forward; right] (unit free)."""
        return np.array([AXES_FR[self.image_x_axis], AXES_FR[self.image_y_axis]], dtype=float)


def make_intrinsics(width_px: int = DEFAULT_WIDTH_PX, height_px: int = DEFAULT_HEIGHT_PX,
                    hfov_rad: float = DEFAULT_HFOV_RAD) -> CameraIntrinsics:
    """Square-pixel pinhole intrinsics with the principal point at the image centre."""
    return CameraIntrinsics.from_hfov(width_px, height_px, hfov_rad)


def _rotation_ne_to_fr(yaw_rad: float) -> np.ndarray:
    """R, shape (2, 2): [forward; right] = R @ [north; east] for a vehicle with this yaw."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, s], [-s, c]])


def ground_to_image_affine(vehicle_pos_ned: np.ndarray, vehicle_yaw_rad: float, plane_z_m: float,
                           mounting: Mounting, intrinsics: CameraIntrinsics) -> np.ndarray:
    """The affine map of the horizontal plane z = ``plane_z_m`` (NED) to the image.

    Args:
        vehicle_pos_ned: camera (vehicle) position, shape (3,) [m].
        vehicle_yaw_rad: vehicle yaw [rad].
        plane_z_m: down coordinate of the plane [m]; the height used is clamped to MIN_HEIGHT_M.
        mounting: camera mounting.
        intrinsics: pinhole intrinsics.

    Returns:
        A, shape (2, 3): [u, v] = A @ [north, east, 1] in pixels.
    """
    height_m = max(float(plane_z_m) - float(vehicle_pos_ned[2]), MIN_HEIGHT_M)
    focal = np.diag([intrinsics.fx_px, intrinsics.fy_px]) / height_m
    linear = focal @ mounting.matrix() @ _rotation_ne_to_fr(vehicle_yaw_rad)  # (2, 2)
    centre = np.array([intrinsics.cx_px, intrinsics.cy_px])
    offset = centre - linear @ np.asarray(vehicle_pos_ned[:2], dtype=float)
    return np.hstack([linear, offset[:, None]])


def project(points_ned: np.ndarray, vehicle_pos_ned: np.ndarray, vehicle_yaw_rad: float,
            mounting: Mounting | None = None, intrinsics: CameraIntrinsics | None = None
            ) -> np.ndarray:
    """Project NED points into the image of the downward camera.

    Args:
        points_ned: shape (N, 3) [m]; each point's own height below the camera is used (clamped to
            MIN_HEIGHT_M, so points at or above the camera land far outside the image).
        vehicle_pos_ned: shape (3,) [m].
        vehicle_yaw_rad: [rad].
        mounting: camera mounting, default x right / y back.
        intrinsics: default 640x480, hfov 2.0 rad.

    Returns:
        Image coordinates, shape (N, 2) [px].
    """
    mounting = mounting or Mounting()
    intrinsics = intrinsics or make_intrinsics()
    pts = np.atleast_2d(np.asarray(points_ned, dtype=float))
    pos = np.asarray(vehicle_pos_ned, dtype=float)
    height_m = np.maximum(pts[:, 2] - pos[2], MIN_HEIGHT_M)  # (N,)
    fr = (pts[:, :2] - pos[:2]) @ _rotation_ne_to_fr(vehicle_yaw_rad).T  # (N, 2) forward, right
    img_dir = fr @ mounting.matrix().T  # (N, 2) along image x, y [m]
    u = intrinsics.cx_px + intrinsics.fx_px * img_dir[:, 0] / height_m
    v = intrinsics.cy_px + intrinsics.fy_px * img_dir[:, 1] / height_m
    return np.stack([u, v], axis=1)


def pad_corners_ned(pad_pos_ned: np.ndarray, pad_yaw_rad: float, pad_size_m: float) -> np.ndarray:
    """The pad's corners in texture order TL, TR, BR, BL, shape (4, 3) NED [m]."""
    c, s = math.cos(pad_yaw_rad), math.sin(pad_yaw_rad)
    x_axis = np.array([c, s])  # texture columns: bearing psi_pad
    y_axis = np.array([-s, c])  # texture rows: bearing psi_pad + 90 deg
    half = pad_size_m / 2.0
    local = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])  # (x, y)
    ne = np.asarray(pad_pos_ned[:2], dtype=float) + local[:, :1] * x_axis + local[:, 1:] * y_axis
    return np.hstack([ne, np.full((4, 1), float(pad_pos_ned[2]))])


def pad_corners_px(vehicle_pos_ned: np.ndarray, vehicle_yaw_rad: float, pad_pos_ned: np.ndarray,
                   pad_yaw_rad: float, pad_size_m: float, mounting: Mounting | None = None,
                   intrinsics: CameraIntrinsics | None = None) -> np.ndarray | None:
    """Image corners of the pad (TL, TR, BR, BL of its texture), consistent with the renderer.

    Returns:
        Shape (4, 2) [px], or None when the pad is not entirely in front of the camera (the
        camera is more than MIN_HEIGHT_M below the pad plane) or a corner is beyond MAX_ABS_PX.
        Corners may lie outside the image.
    """
    if float(pad_pos_ned[2]) - float(vehicle_pos_ned[2]) < -MIN_HEIGHT_M:
        return None
    corners = project(pad_corners_ned(pad_pos_ned, pad_yaw_rad, pad_size_m), vehicle_pos_ned,
                      vehicle_yaw_rad, mounting, intrinsics)
    if not np.all(np.abs(corners) < MAX_ABS_PX):
        return None
    return corners


def corners_theta_rad(corners_px: np.ndarray) -> float:
    """Direction of the template x axis (TL -> TR, BL -> BR mean) in the image, folded [rad]."""
    d = (corners_px[1] - corners_px[0]) + (corners_px[2] - corners_px[3])
    return fold_angle(math.atan2(float(d[1]), float(d[0])))


def make_ground_tile(seed: int, side_px: int = GROUND_TILE_PX,
                     contrast: float = GROUND_CONTRAST) -> np.ndarray:
    """A seeded, periodic (tileable), low-contrast ground texture.

    White noise filtered in the frequency domain with a mix of band-passes (grass/soil blotches at
    several scales); periodic by construction so that it tiles without seams.

    Returns:
        BGR uint8, shape (side_px, side_px, 3).
    """
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((side_px, side_px))
    f = np.fft.fftfreq(side_px)  # [cycles / px]
    radius = np.hypot(f[:, None], f[None, :])
    gain = np.zeros_like(radius)
    for scale_px, weight in ((160.0, 1.0), (40.0, 0.6), (10.0, 0.35), (3.0, 0.2)):
        gain += weight * np.exp(-0.5 * (radius * scale_px) ** 2)
    gain[0, 0] = 0.0
    field = np.real(np.fft.ifft2(np.fft.fft2(noise) * gain))
    field *= contrast / max(float(field.std()), 1e-9)
    base_bgr = np.array([70.0, 105.0, 110.0])  # dull olive-brown
    tint_bgr = np.array([0.8, 1.0, 0.9])
    img = base_bgr + field[..., None] * tint_bgr
    return np.clip(img, 0, 255).astype(np.uint8)


def _mip_levels(image: np.ndarray, min_side_px: int = 8) -> list[np.ndarray]:
    """The image and successive ``cv2.pyrDown`` halvings down to ``min_side_px``."""
    levels = [np.ascontiguousarray(image)]
    while min(levels[-1].shape[:2]) >= 2 * min_side_px:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _pick_level(levels: list[np.ndarray], texture_px_per_image_px: float) -> int:
    """The finest level whose minification stays below MIP_MAX_MINIFICATION."""
    level = 0
    while (level + 1 < len(levels)
           and texture_px_per_image_px / (2 ** level) > MIP_MAX_MINIFICATION):
        level += 1
    return level


class Renderer:
    """Renders the downward camera's view of a textured ground and a landing pad.

    Output and scratch buffers are allocated once; :meth:`render` returns the same array each time
    (copy it if you keep it across calls).

    Args:
        pad_image: the pad texture, BGR uint8 (H, W, 3); H may differ from W (it is stretched onto
            the square pad).
        pad_size_m: side of the square pad [m].
        ground_seed: seed of the procedural ground texture.
        mounting: camera mounting.
        intrinsics: camera intrinsics; the image size is (2*cy, 2*cx) rounded.

    Raises:
        ValueError: if the pad image is not BGR uint8 or the pad size is not positive.
    """

    def __init__(self, pad_image: np.ndarray, pad_size_m: float, ground_seed: int,
                 mounting: Mounting | None = None, intrinsics: CameraIntrinsics | None = None,
                 width_px: int | None = None, height_px: int | None = None) -> None:
        if pad_image.dtype != np.uint8 or pad_image.ndim != 3 or pad_image.shape[2] != 3:
            raise ValueError(f"pad image must be BGR uint8 HxWx3, got {pad_image.dtype} "
                             f"{pad_image.shape}")
        if not pad_size_m > 0:
            raise ValueError(f"pad_size_m must be > 0, got {pad_size_m!r}")
        self.mounting = mounting or Mounting()
        self.intrinsics = intrinsics or make_intrinsics()
        self.width_px = width_px or int(round(2 * self.intrinsics.cx_px))
        self.height_px = height_px or int(round(2 * self.intrinsics.cy_px))
        self.pad_size_m = float(pad_size_m)
        self._pad_levels = [cv2.copyMakeBorder(t, 1, 1, 1, 1, cv2.BORDER_REPLICATE)
                            for t in _mip_levels(pad_image)]
        self._alpha_levels = [cv2.copyMakeBorder(np.ones(t.shape[:2], np.float32), 1, 1, 1, 1,
                                                 cv2.BORDER_CONSTANT, value=0.0)
                              for t in _mip_levels(pad_image)]
        # Each ground level tiled n x n: enough that any view (at most MIP_MAX_MINIFICATION
        # texels per pixel over the image diagonal) fits after a shift by whole tiles.
        footprint_px = MIP_MAX_MINIFICATION * math.hypot(self.width_px, self.height_px) + 2
        tiles = _mip_levels(make_ground_tile(ground_seed), min_side_px=64)
        self._ground_tile_px = [t.shape[0] for t in tiles]
        self._ground_levels = [np.tile(t, (n, n, 1)) for t in tiles
                               for n in [math.ceil(footprint_px / t.shape[0]) + 1]]
        self._out = np.zeros((self.height_px, self.width_px, 3), np.uint8)
        n_px = self.height_px * self.width_px
        self._scratch_bgr = np.empty(n_px * 3, np.uint8)  # pad ROI views of these, no realloc
        self._scratch_cover = np.empty(n_px, np.float32)
        self._scratch_rest = np.empty(n_px, np.float32)

    def _texture_to_image(self, ground_to_image: np.ndarray, texture_to_ground: np.ndarray
                          ) -> np.ndarray:
        """Compose two affine maps (2x3 each): texture -> ground -> image."""
        g2i = np.vstack([ground_to_image, [0.0, 0.0, 1.0]])
        t2g = np.vstack([texture_to_ground, [0.0, 0.0, 1.0]])
        return (g2i @ t2g)[:2]

    def render(self, vehicle_pos_ned: np.ndarray, vehicle_yaw_rad: float,
               pad_pos_ned: np.ndarray, pad_yaw_rad: float) -> np.ndarray:
        """Render one frame.

        Args:
            vehicle_pos_ned: shape (3,) [m]; heights below MIN_HEIGHT_M are clamped.
            vehicle_yaw_rad: [rad].
            pad_pos_ned: pad centre, shape (3,) [m]; the ground plane is at the pad's z.
            pad_yaw_rad: bearing of the pad texture's x axis [rad].

        Returns:
            The image, BGR uint8 (height_px, width_px, 3); the renderer's own buffer.
        """
        plane_z = float(pad_pos_ned[2])
        g2i = ground_to_image_affine(np.asarray(vehicle_pos_ned, float), vehicle_yaw_rad, plane_z,
                                     self.mounting, self.intrinsics)
        image_px_per_m = math.sqrt(abs(np.linalg.det(g2i[:, :2])))
        size = (self.width_px, self.height_px)

        # Ground: texture pixel (c, r) at north = r * m_per_px, east = c * m_per_px, periodic
        # with the tile. The level is stored as n x n tiles and the map is shifted by whole
        # tiles so the view falls inside it (OpenCV's BORDER_WRAP path is several times slower).
        level = _pick_level(self._ground_levels, 1.0 / (GROUND_M_PER_PX * image_px_per_m))
        tex = self._ground_levels[level]
        tile_px = self._ground_tile_px[level]
        m_per_px = GROUND_M_PER_PX * self._ground_tile_px[0] / tile_px
        t2g = np.array([[0.0, m_per_px, 0.0], [m_per_px, 0.0, 0.0]])
        t2i = self._texture_to_image(g2i, t2g)
        i2t = np.linalg.inv(np.vstack([t2i, [0.0, 0.0, 1.0]]))[:2]
        view = np.array([[0, 0], [self.width_px, 0], [self.width_px, self.height_px],
                         [0, self.height_px]], float) @ i2t[:, :2].T + i2t[:, 2]
        shift_px = np.floor(view.min(axis=0) / tile_px) * tile_px  # whole tiles (c, r)
        t2g[:, 2] = t2g[:, :2] @ shift_px
        cv2.warpAffine(tex, self._texture_to_image(g2i, t2g), size, dst=self._out,
                       flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)

        # Pad, anti-aliased: the texture (with a 1 px replicated rim) and its coverage (1 inside,
        # 0 on a 1 px rim, so bilinear sampling gives 0.5 exactly on the pad's edge) are warped
        # into the pad's bounding box only and blended over the ground.
        pad_px_per_m = (self._pad_levels[0].shape[1] - 2) / self.pad_size_m
        level = _pick_level(self._pad_levels, pad_px_per_m / image_px_per_m)
        tex, alpha = self._pad_levels[level], self._alpha_levels[level]
        h_px, w_px = tex.shape[0] - 2, tex.shape[1] - 2
        sx, sy = self.pad_size_m / w_px, self.pad_size_m / h_px  # [m / texture px]
        c, s = math.cos(pad_yaw_rad), math.sin(pad_yaw_rad)
        x_axis, y_axis = np.array([c, s]), np.array([-s, c])  # NE unit vectors
        half = self.pad_size_m / 2.0
        # Rimmed texture pixel centre (c, r) -> pad-local ((c - 0.5) sx - half, ...) [m].
        origin = (np.asarray(pad_pos_ned[:2], float) - (0.5 * sx + half) * x_axis
                  - (0.5 * sy + half) * y_axis)
        t2i = self._texture_to_image(g2i, np.column_stack([sx * x_axis, sy * y_axis, origin]))
        rim = np.array([[0, 0], [w_px + 2, 0], [w_px + 2, h_px + 2], [0, h_px + 2]], float)
        corners = rim @ t2i[:, :2].T + t2i[:, 2]
        x0, y0 = np.maximum(np.floor(corners.min(axis=0)).astype(int) - 1, 0)
        x1 = min(int(math.ceil(corners[:, 0].max())) + 2, self.width_px)
        y1 = min(int(math.ceil(corners[:, 1].max())) + 2, self.height_px)
        if x1 <= x0 or y1 <= y0:
            return self._out  # pad wholly outside the image
        w, h = x1 - x0, y1 - y0
        t2roi = t2i.copy()
        t2roi[:, 2] -= (x0, y0)
        pad_roi = self._scratch_bgr[: h * w * 3].reshape(h, w, 3)
        cover = self._scratch_cover[: h * w].reshape(h, w)
        cover_rest = self._scratch_rest[: h * w].reshape(h, w)
        cv2.warpAffine(tex, t2roi, (w, h), dst=pad_roi, flags=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
        cv2.warpAffine(alpha, t2roi, (w, h), dst=cover, flags=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        np.subtract(1.0, cover, out=cover_rest)
        out_roi = self._out[y0:y1, x0:x1]
        cv2.blendLinear(pad_roi, out_roi, cover, cover_rest, dst=out_roi)
        return self._out
