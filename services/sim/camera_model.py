"""Synthetic camera: pinhole (+ lens distortion) projection of the ground and an OpenCV renderer.

Pure core: numbers and arrays in, numbers and arrays out (no Zenoh, no settings, no I/O).

Conventions (shared with the controller, see ``/work/shared`` and :mod:`services.sim`):

* Vehicle: PX4 local NED [m]; attitude roll, pitch, yaw (body FRD, ZYX Euler) [rad].
* Camera: OpenCV axes (x image right, y image down, z along the optical axis). Mounted nadir
  (``Mounting``): image x along body axis ``image_x_axis``, image y along ``image_y_axis``, the
  optical axis along body down; then rotated by the mounting angles (``Rz(yaw) Ry(pitch)
  Rx(roll)`` about body axes) and displaced by the lever arm (body FRD). ``body_fixed`` cameras
  tilt with the vehicle; otherwise an ideal gimbal keeps the view level (only yaw follows). With
  the default (x right, y back), level, a ground point at body offset (forward f, right r) seen
  from height h is at ``(cx + fx*r/h, cy - fy*f/h)``.
* Lens: OpenCV's radial-tangential model with the coefficients in ``CameraIntrinsics.distortion``
  (k1, k2, p1, p2[, k3[, k4, k5, k6]]): x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 +
  k5 r^4 + k6 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2), y_d likewise.
* Pad texture: column axis -> the pad's own x axis, along NED bearing ``psi_pad``; row axis (down)
  -> bearing ``psi_pad + 90 deg`` (a rotation, not a mirror). The texture covers the pad square
  exactly, pixel i spanning [i, i+1) / width of the side.

A horizontal plane maps to the (undistorted) image by a homography; the renderer warps the
ground and the pad each with one (``cv2.warpPerspective``), choosing a pre-filtered texture level
(mipmap) so that minified textures do not alias, paints the sky where rays miss the ground, and
looks each distorted pixel up through the lens directly (a precomputed grid of the pinhole
pixel every image pixel sees, mapped per frame with ``cv2.perspectiveTransform`` and sampled
with ``cv2.remap``): distortion costs about as much as no distortion.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from schemas import CameraIntrinsics
from schemas.angles import fold_angle
from services.sim.dynamics import rotation_ned_from_body

DEFAULT_WIDTH_PX = 640  # [px] the original Gazebo camera
DEFAULT_HEIGHT_PX = 480  # [px]
DEFAULT_HFOV_RAD = 2.0  # [rad] horizontal field of view of the original Gazebo camera
MIN_HEIGHT_M = 0.05  # [m] camera height used when the vehicle is on (or below) the ground
MAX_ABS_PX = 1e6  # [px] projections beyond this are not reported (schemas.Pixel range)
GROUND_TILE_PX = 1024  # [px] side of the periodic ground texture tile
GROUND_M_PER_PX = 0.02  # [m/px] ground texture resolution (tile = 20.48 m, repeated)
GROUND_CONTRAST = 22.0  # [grey levels] standard deviation of the ground texture
MIP_MAX_MINIFICATION = 1.5  # [texture px / image px] above it, use a coarser texture level
SKY_BGR = (235, 206, 180)  # pale blue, where a ray misses the ground (beyond the horizon)

AXES_FRD: dict[str, tuple[float, float, float]] = {
    "forward": (1.0, 0.0, 0.0),
    "back": (-1.0, 0.0, 0.0),
    "right": (0.0, 1.0, 0.0),
    "left": (0.0, -1.0, 0.0),
}
"""Unit vector of each mounting name in body FRD coordinates."""


@dataclass(frozen=True)
class Mounting:
    """How the camera sits on the body.

    Attributes:
        image_x_axis, image_y_axis: body axes the image x / y axes point along (nadir view).
        body_fixed: the camera tilts with the vehicle (False: a level gimbal that yaws with it).
        roll_deg, pitch_deg, yaw_deg: rotation from the nadir mounting, ``Rz Ry Rx`` about body
            axes [deg].
        lever_arm_frd_m: camera position in the body frame [m].

    Raises:
        ValueError: if an axis name is unknown or the two axes are not perpendicular.
    """

    image_x_axis: str = "right"
    image_y_axis: str = "back"
    body_fixed: bool = True
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    lever_arm_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in (self.image_x_axis, self.image_y_axis):
            if name not in AXES_FRD:
                raise ValueError(f"camera axis {name!r} is not one of {sorted(AXES_FRD)}")
        ax, ay = np.array(AXES_FRD[self.image_x_axis]), np.array(AXES_FRD[self.image_y_axis])
        if abs(float(ax @ ay)) > 0.5:
            raise ValueError(f"image_x_axis={self.image_x_axis!r} and image_y_axis="
                             f"{self.image_y_axis!r} must be perpendicular body axes")

    def camera_axes_body(self) -> np.ndarray:
        """C, shape (3, 3): columns are the camera x, y, z axes in body FRD."""
        nadir = np.column_stack([AXES_FRD[self.image_x_axis], AXES_FRD[self.image_y_axis],
                                 (0.0, 0.0, 1.0)])
        extra = rotation_ned_from_body(math.radians(self.roll_deg), math.radians(self.pitch_deg),
                                       math.radians(self.yaw_deg))
        return extra @ nadir


def make_intrinsics(width_px: int = DEFAULT_WIDTH_PX, height_px: int = DEFAULT_HEIGHT_PX,
                    hfov_rad: float = DEFAULT_HFOV_RAD, distortion: tuple[float, ...] = ()
                    ) -> CameraIntrinsics:
    """Square-pixel pinhole intrinsics with the principal point at the image centre."""
    k = CameraIntrinsics.from_hfov(width_px, height_px, hfov_rad)
    if not any(distortion):
        return k
    return k.model_copy(update={"distortion": tuple(float(d) for d in distortion)})


def camera_pose(vehicle_pos_ned: np.ndarray, vehicle_yaw_rad: float, mounting: Mounting,
                roll_rad: float = 0.0, pitch_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(R, c): p_camera = R @ (p_ned - c); c the camera position NED, shape (3,) [m]."""
    if not mounting.body_fixed:
        roll_rad = pitch_rad = 0.0
    r_nb = rotation_ned_from_body(roll_rad, pitch_rad, vehicle_yaw_rad)
    r_nc = r_nb @ mounting.camera_axes_body()
    centre = np.asarray(vehicle_pos_ned, dtype=float) + r_nb @ np.asarray(
        mounting.lever_arm_frd_m, dtype=float)
    return r_nc.T, centre  # C is orthogonal (possibly a mirror), so its inverse is C'


def distort_normalized(xy: np.ndarray, coefficients: tuple[float, ...]) -> np.ndarray:
    """OpenCV's radial-tangential distortion of normalised coordinates, shape (N, 2)."""
    if not coefficients:
        return xy
    d = list(coefficients) + [0.0] * (8 - len(coefficients))
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def undistort_normalized(xy_d: np.ndarray, coefficients: tuple[float, ...],
                         iterations: int = 30) -> np.ndarray:
    """Invert :func:`distort_normalized` by fixed-point iteration, shape (N, 2)."""
    xy = xy_d.copy()
    for _ in range(iterations):
        step = xy_d - distort_normalized(xy, coefficients)
        xy += step
        if float(np.abs(step).max()) < 1e-12:
            break
    return xy


def project(points_ned: np.ndarray, vehicle_pos_ned: np.ndarray, vehicle_yaw_rad: float,
            mounting: Mounting | None = None, intrinsics: CameraIntrinsics | None = None,
            roll_rad: float = 0.0, pitch_rad: float = 0.0) -> np.ndarray:
    """Project NED points into the camera image (with the intrinsics' lens distortion).

    Args:
        points_ned: shape (N, 3) [m]; depths along the optical axis are clamped to MIN_HEIGHT_M
            (points at or behind the camera land far outside the image).
        vehicle_pos_ned: shape (3,) [m].
        vehicle_yaw_rad: vehicle yaw [rad].
        mounting: camera mounting, default x right / y back, no lever arm.
        intrinsics: default 640x480, hfov 2.0 rad, no distortion.
        roll_rad: vehicle roll [rad].
        pitch_rad: vehicle pitch [rad].

    Returns:
        Image coordinates, shape (N, 2) [px].
    """
    mounting = mounting or Mounting()
    intrinsics = intrinsics or make_intrinsics()
    pts = np.atleast_2d(np.asarray(points_ned, dtype=float))
    r_cn, centre = camera_pose(vehicle_pos_ned, vehicle_yaw_rad, mounting, roll_rad, pitch_rad)
    pc = (pts - centre) @ r_cn.T  # (N, 3) camera frame
    depth = np.maximum(pc[:, 2], MIN_HEIGHT_M)
    xy = distort_normalized(pc[:, :2] / depth[:, None], intrinsics.distortion)
    return np.stack([intrinsics.cx_px + intrinsics.fx_px * xy[:, 0],
                     intrinsics.cy_px + intrinsics.fy_px * xy[:, 1]], axis=1)


def plane_homography(vehicle_pos_ned: np.ndarray, vehicle_yaw_rad: float, plane_z_m: float,
                     mounting: Mounting, intrinsics: CameraIntrinsics, roll_rad: float = 0.0,
                     pitch_rad: float = 0.0) -> np.ndarray:
    """H, shape (3, 3): [u, v, w] = H @ [north, east, 1] for the plane z = ``plane_z_m`` (NED).

    Undistorted pixels (the pinhole part only). The camera is kept at least MIN_HEIGHT_M above
    the plane.
    """
    r_cn, centre = camera_pose(vehicle_pos_ned, vehicle_yaw_rad, mounting, roll_rad, pitch_rad)
    centre = centre.copy()
    centre[2] = min(centre[2], plane_z_m - MIN_HEIGHT_M)
    k = np.array([[intrinsics.fx_px, 0.0, intrinsics.cx_px], [0.0, intrinsics.fy_px,
                                                              intrinsics.cy_px], [0, 0, 1.0]])
    return k @ np.column_stack([r_cn[:, 0], r_cn[:, 1], r_cn[:, 2] * plane_z_m - r_cn @ centre])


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
                   intrinsics: CameraIntrinsics | None = None, roll_rad: float = 0.0,
                   pitch_rad: float = 0.0) -> np.ndarray | None:
    """Image corners of the pad (TL, TR, BR, BL of its texture), consistent with the renderer.

    Returns:
        Shape (4, 2) [px], or None when the pad is not entirely in front of the camera (the
        camera is more than MIN_HEIGHT_M below the pad plane, or a corner is behind it) or a
        corner is beyond MAX_ABS_PX. Corners may lie outside the image.
    """
    if float(pad_pos_ned[2]) - float(vehicle_pos_ned[2]) < -MIN_HEIGHT_M:
        return None
    mounting = mounting or Mounting()
    corners_ned = pad_corners_ned(pad_pos_ned, pad_yaw_rad, pad_size_m)
    r_cn, centre = camera_pose(vehicle_pos_ned, vehicle_yaw_rad, mounting, roll_rad, pitch_rad)
    centre = centre.copy()
    centre[2] = min(centre[2], float(pad_pos_ned[2]) - MIN_HEIGHT_M)  # as the renderer clamps
    if np.any((corners_ned - centre) @ r_cn[2] <= 0.0):
        return None
    corners = project(corners_ned, vehicle_pos_ned, vehicle_yaw_rad, mounting, intrinsics,
                      roll_rad, pitch_rad)
    if not np.all(np.abs(corners) < MAX_ABS_PX):
        return None
    return corners


def corners_theta_rad(corners_px: np.ndarray) -> float:
    """Direction of the template x axis (TL -> TR, BL -> BR mean) in the image, folded [rad]."""
    d = (corners_px[1] - corners_px[0]) + (corners_px[2] - corners_px[3])
    return fold_angle(math.atan2(float(d[1]), float(d[0])))


@functools.lru_cache(maxsize=2)
def _ground_gain(side_px: int) -> np.ndarray:
    """The ground texture's spectral gain on the ``rfft2`` grid (a mix of Gaussian bands)."""
    f = np.fft.fftfreq(side_px)  # [cycles / px]
    radius = np.hypot(f[:, None], np.fft.rfftfreq(side_px)[None, :])
    gain = np.zeros_like(radius)
    for scale_px, weight in ((160.0, 1.0), (40.0, 0.6), (10.0, 0.35), (3.0, 0.2)):
        gain += weight * np.exp(-0.5 * (radius * scale_px) ** 2)
    gain[0, 0] = 0.0
    gain.setflags(write=False)
    return gain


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
    field = np.fft.irfft2(np.fft.rfft2(noise) * _ground_gain(side_px), s=noise.shape)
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


@functools.lru_cache(maxsize=4)
def _undistorted_grid(fx_px: float, fy_px: float, cx_px: float, cy_px: float,
                      distortion: tuple[float, ...], width_px: int, height_px: int) -> np.ndarray:
    """Where each pixel of the distorted image looks, as an ideal pinhole pixel.

    Returns float32 (height_px * width_px, 1, 2), row-major, for ``cv2.perspectiveTransform``.
    Cached: the same camera is built for every trial of an evaluation.

    Raises:
        ValueError: if the distortion folds over inside the image (not invertible there).
    """
    u, v = np.meshgrid(np.arange(width_px, dtype=np.float64),
                       np.arange(height_px, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], axis=1)
    und = undistort_normalized((pts - (cx_px, cy_px)) / (fx_px, fy_px), distortion)
    back_px = distort_normalized(und, distortion) * (fx_px, fy_px) + (cx_px, cy_px)
    if not np.all(np.abs(back_px - pts) < 0.01):
        raise ValueError(f"lens distortion {distortion} folds over inside the "
                         f"{width_px}x{height_px} image; use smaller coefficients")
    grid = (und * (fx_px, fy_px) + (cx_px, cy_px)).astype(np.float32).reshape(-1, 1, 2)
    grid.setflags(write=False)
    return grid


LENS_MAP_STEP_PX = 4  # [px] the ground's lens map is exact on this grid, bilinear between


def _coarse_undistorted_grid(fx_px: float, fy_px: float, cx_px: float, cy_px: float,
                             distortion: tuple[float, ...], width_px: int, height_px: int
                             ) -> tuple[np.ndarray, tuple[int, int]]:
    """:func:`_undistorted_grid` at every ``LENS_MAP_STEP_PX``-th pixel, one step beyond each edge.

    Sample (i, j) sits at image pixel (s j - s/2 - 0.5, s i - s/2 - 0.5), s the step: where
    ``cv2.resize`` by s puts source sample (i, j) in a map offset by s (see ``_warp``), so the
    upsampled map is exact at the samples and bilinear between them.

    Returns:
        float32 (rows * cols, 1, 2) and (rows, cols).
    """
    s = LENS_MAP_STEP_PX
    cols, rows = -(-width_px // s) + 2, -(-height_px // s) + 2
    u, v = np.meshgrid(s * np.arange(cols) - s / 2 - 0.5, s * np.arange(rows) - s / 2 - 0.5)
    pts = np.stack([u.ravel(), v.ravel()], axis=1)
    und = undistort_normalized((pts - (cx_px, cy_px)) / (fx_px, fy_px), distortion)
    grid = (und * (fx_px, fy_px) + (cx_px, cy_px)).astype(np.float32).reshape(-1, 1, 2)
    return grid, (rows, cols)


class Renderer:
    """Renders the camera's view of a textured ground and a landing pad.

    Output and scratch buffers are allocated once; :meth:`render` returns the same array each time
    (copy it if you keep it across calls).

    Args:
        pad_image: the pad texture, BGR uint8 (H, W, 3); H may differ from W (it is stretched onto
            the square pad).
        pad_size_m: side of the square pad [m].
        ground_seed: seed of the procedural ground texture.
        mounting: camera mounting.
        intrinsics: camera intrinsics (with distortion); the image size is (2*cy, 2*cx) rounded
            unless given.

    Raises:
        ValueError: if the pad image is not BGR uint8, the pad size is not positive, or the lens
            distortion folds over inside the image.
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
        k = self.intrinsics
        self._pinhole = CameraIntrinsics(fx_px=k.fx_px, fy_px=k.fy_px, cx_px=k.cx_px,
                                         cy_px=k.cy_px)
        self._lens_grid = (None if not any(k.distortion) else _undistorted_grid(
            k.fx_px, k.fy_px, k.cx_px, k.cy_px, k.distortion, self.width_px, self.height_px))
        self._coarse_lens = (None if self._lens_grid is None else _coarse_undistorted_grid(
            k.fx_px, k.fy_px, k.cx_px, k.cy_px, k.distortion, self.width_px, self.height_px))
        # Each ground level tiled n x n: enough that a level view (at most MIP_MAX_MINIFICATION
        # texels per pixel over the image diagonal, 1.5 x for the lens) fits after a shift by
        # whole tiles.
        footprint_px = MIP_MAX_MINIFICATION * 1.5 * math.hypot(self.width_px, self.height_px) + 2
        tiles = _mip_levels(make_ground_tile(ground_seed), min_side_px=64)
        self._ground_tile_px = [t.shape[0] for t in tiles]
        self._ground_levels = [np.tile(t, (n, n, 1)) for t in tiles
                               for n in [math.ceil(footprint_px / t.shape[0]) + 1]]
        self._out = np.zeros((self.height_px, self.width_px, 3), np.uint8)
        n_px = self.height_px * self.width_px
        self._scratch_bgr = np.empty(n_px * 3, np.uint8)  # pad ROI views of these, no realloc
        self._scratch_cover = np.empty(n_px, np.float32)
        self._scratch_rest = np.empty(n_px, np.float32)
        if self._lens_grid is None:
            u, v = np.meshgrid(np.arange(self.width_px, dtype=np.float32),
                               np.arange(self.height_px, dtype=np.float32))
        else:
            u = self._lens_grid[:, 0, 0].reshape(self.height_px, self.width_px)
            v = self._lens_grid[:, 0, 1].reshape(self.height_px, self.width_px)
        self._grid_u, self._grid_v = u, v  # pinhole pixel of each pixel (sky test, lens bbox)
        self._border_uv = np.concatenate([
            np.stack([u[0], v[0]], 1), np.stack([u[-1], v[-1]], 1),
            np.stack([u[:, 0], v[:, 0]], 1), np.stack([u[:, -1], v[:, -1]], 1)]).astype(float)

    def _warp(self, src: np.ndarray, t2i: np.ndarray, x0: int, y0: int, dst: np.ndarray,
              border: int, value: float = 0.0) -> None:
        """Warp ``src`` into ``dst``, the image's ROI at (x0, y0).

        ``t2i`` maps texture pixels to pinhole image pixels; the lens (if any) comes after.
        """
        h, w = dst.shape[:2]
        if self._lens_grid is None:
            shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ t2i
            cv2.warpPerspective(src, shift, (w, h), dst=dst, flags=cv2.INTER_LINEAR,
                                borderMode=border, borderValue=value)
            return
        if (w, h) == (self.width_px, self.height_px) and self._coarse_lens is not None:
            # The whole image (the ground): the map through the homography and the lens is
            # smooth; computed on the coarse grid and upsampled, it is within 0.03 image px
            # of the per-pixel transform on the default camera, and saves ~1 ms of a 9-14 ms
            # render (the remap itself, memory-bound on the tiled texture, is the rest).
            coarse, (rows, cols) = self._coarse_lens
            s = LENS_MAP_STEP_PX
            where_c = cv2.perspectiveTransform(coarse, np.linalg.inv(t2i)).reshape(rows, cols, 2)
            where = cv2.resize(where_c, (cols * s, rows * s), interpolation=cv2.INTER_LINEAR)
            cv2.remap(src, where[s:s + h, s:s + w], None, cv2.INTER_LINEAR, dst=dst,
                      borderMode=border, borderValue=value)
            return
        grid = self._lens_grid
        if (w, h) != (self.width_px, self.height_px):
            grid = grid.reshape(self.height_px, self.width_px, 2)[y0:y0 + h, x0:x0 + w]
            grid = np.ascontiguousarray(grid).reshape(-1, 1, 2)
        where = cv2.perspectiveTransform(grid, np.linalg.inv(t2i)).reshape(h, w, 2)
        cv2.remap(src, where, None, cv2.INTER_LINEAR, dst=dst, borderMode=border,
                  borderValue=value)

    def _texture_to_image(self, ground_to_image: np.ndarray, texture_to_ground: np.ndarray
                          ) -> np.ndarray:
        """Compose ground -> image (3x3) with texture -> ground (2x3 affine): a 3x3 map."""
        return ground_to_image @ np.vstack([texture_to_ground, [0.0, 0.0, 1.0]])

    @staticmethod
    def _px_per_m(h: np.ndarray, ne: np.ndarray) -> float:
        """Local image scale of the plane map ``h`` at ground point ``ne`` [px/m]."""
        x = h @ np.array([ne[0], ne[1], 1.0])
        jac = (h[:2, :2] * x[2] - np.outer(x[:2], h[2, :2])) / (x[2] * x[2])
        return math.sqrt(abs(float(np.linalg.det(jac))))

    def render(self, vehicle_pos_ned: np.ndarray, vehicle_yaw_rad: float,
               pad_pos_ned: np.ndarray, pad_yaw_rad: float, roll_rad: float = 0.0,
               pitch_rad: float = 0.0, ground_z_m: float | None = None,
               pad_visible_fraction: float = 1.0) -> np.ndarray:
        """Render one frame.

        Args:
            vehicle_pos_ned: shape (3,) [m]; the camera stays MIN_HEIGHT_M above each plane.
            vehicle_yaw_rad: vehicle yaw [rad].
            pad_pos_ned: pad centre, shape (3,) [m].
            pad_yaw_rad: bearing of the pad texture's x axis [rad].
            roll_rad: vehicle roll [rad].
            pitch_rad: vehicle pitch [rad].
            ground_z_m: the ground plane's down coordinate (default: the pad's).
            pad_visible_fraction: 1 draws the whole pad; less hides a band of the texture's first
                columns (an occluder), 0 hides the pad.

        Returns:
            The image, BGR uint8 (height_px, width_px, 3); the renderer's own buffer.
        """
        pos = np.asarray(vehicle_pos_ned, float)
        plane_z = float(pad_pos_ned[2]) if ground_z_m is None else float(ground_z_m)
        out = self._out
        g2i = plane_homography(pos, vehicle_yaw_rad, plane_z, self.mounting, self._pinhole,
                               roll_rad, pitch_rad)
        i2g = np.linalg.inv(g2i)
        border = self._border_uv  # the image's edge, as pinhole pixels
        w_border = border @ i2g[2, :2] + i2g[2, 2]
        horizon = not np.all(w_border > 0)
        # Ground point seen at the principal point (or, looking above the horizon, below us).
        centre = i2g @ np.array([self._pinhole.cx_px, self._pinhole.cy_px, 1.0])
        centre_ne = centre[:2] / centre[2] if centre[2] > 0 else pos[:2]
        image_px_per_m = self._px_per_m(g2i, centre_ne)

        # Ground: texture pixel (c, r) at north = r * m_per_px, east = c * m_per_px, periodic
        # with the tile. The level is stored as n x n tiles and the map is shifted by whole
        # tiles so the view falls inside it (OpenCV's BORDER_WRAP path is several times slower).
        level = _pick_level(self._ground_levels, 1.0 / (GROUND_M_PER_PX * image_px_per_m))
        tex = self._ground_levels[level]
        tile_px = self._ground_tile_px[level]
        m_per_px = GROUND_M_PER_PX * self._ground_tile_px[0] / tile_px
        if not horizon:
            view_ne = (border @ i2g[:2, :2].T + i2g[:2, 2]) / w_border[:, None]
            low_ne = view_ne.min(axis=0)
        else:
            low_ne = centre_ne - tex.shape[0] * m_per_px / 2
        shift_px = np.floor(low_ne[::-1] / m_per_px / tile_px) * tile_px  # whole tiles (c, r)
        t2g = np.array([[0.0, m_per_px, m_per_px * shift_px[1]],
                        [m_per_px, 0.0, m_per_px * shift_px[0]]])
        self._warp(tex, self._texture_to_image(g2i, t2g), 0, 0, out, cv2.BORDER_WRAP)
        if horizon:
            # The horizon is in view: rays with w <= 0 never reach the ground.
            sky = (i2g[2, 0] * self._grid_u + i2g[2, 1] * self._grid_v + i2g[2, 2]) <= 0
            out[sky] = SKY_BGR

        if pad_visible_fraction > 0.0:
            self._draw_pad(pos, vehicle_yaw_rad, np.asarray(pad_pos_ned, float), pad_yaw_rad,
                           roll_rad, pitch_rad, pad_visible_fraction)
        return self._out

    def _draw_pad(self, pos: np.ndarray, yaw_rad: float, pad_pos: np.ndarray, pad_yaw_rad: float,
                  roll_rad: float, pitch_rad: float, visible_fraction: float) -> None:
        """Blend the pad (anti-aliased) over the image.

        The texture (with a 1 px replicated rim) and its coverage (1 inside, 0 on a 1 px rim, so
        bilinear sampling gives 0.5 exactly on the pad's edge) are warped into the pad's bounding
        box only and blended over the ground.
        """
        out = self._out
        g2i = plane_homography(pos, yaw_rad, float(pad_pos[2]), self.mounting, self._pinhole,
                               roll_rad, pitch_rad)
        image_px_per_m = self._px_per_m(g2i, pad_pos[:2])
        pad_px_per_m = (self._pad_levels[0].shape[1] - 2) / self.pad_size_m
        level = _pick_level(self._pad_levels, pad_px_per_m / image_px_per_m)
        tex, alpha = self._pad_levels[level], self._alpha_levels[level]
        h_px, w_px = tex.shape[0] - 2, tex.shape[1] - 2
        if visible_fraction < 1.0:
            alpha = alpha.copy()
            alpha[:, : 1 + int(round((1.0 - visible_fraction) * w_px))] = 0.0
        sx, sy = self.pad_size_m / w_px, self.pad_size_m / h_px  # [m / texture px]
        c, s = math.cos(pad_yaw_rad), math.sin(pad_yaw_rad)
        x_axis, y_axis = np.array([c, s]), np.array([-s, c])  # NE unit vectors
        half = self.pad_size_m / 2.0
        # Rimmed texture pixel centre (c, r) -> pad-local ((c - 0.5) sx - half, ...) [m].
        origin = pad_pos[:2] - (0.5 * sx + half) * x_axis - (0.5 * sy + half) * y_axis
        t2i = self._texture_to_image(g2i, np.column_stack([sx * x_axis, sy * y_axis, origin]))
        rim = np.array([[0, 0, 1], [w_px + 2, 0, 1], [w_px + 2, h_px + 2, 1], [0, h_px + 2, 1]],
                       float) @ t2i.T
        if np.any(rim[:, 2] <= 0):
            return  # part of the pad is behind the camera: not drawn
        corners = rim[:, :2] / rim[:, 2:]
        if not np.all(np.abs(corners) < MAX_ABS_PX):
            return
        if self._lens_grid is not None:
            # The rim's outline through the lens (its edges bow): 16 points per edge.
            t = np.linspace(0.0, 1.0, 16, endpoint=False)[:, None]
            outline = np.concatenate([a + t * (b - a) for a, b in
                                      zip(corners, np.roll(corners, -1, axis=0), strict=True)])
            k = self.intrinsics
            xy = (outline - (k.cx_px, k.cy_px)) / (k.fx_px, k.fy_px)
            corners = distort_normalized(xy, k.distortion) * (k.fx_px, k.fy_px) + (k.cx_px,
                                                                                   k.cy_px)
        width, height = out.shape[1], out.shape[0]
        x0, y0 = np.maximum(np.floor(corners.min(axis=0)).astype(int) - 1, 0)
        x1 = min(int(math.ceil(corners[:, 0].max())) + 2, width)
        y1 = min(int(math.ceil(corners[:, 1].max())) + 2, height)
        if x1 <= x0 or y1 <= y0:
            return  # pad wholly outside the image
        w, h = x1 - x0, y1 - y0
        pad_roi = self._scratch_bgr[: h * w * 3].reshape(h, w, 3)
        cover = self._scratch_cover[: h * w].reshape(h, w)
        cover_rest = self._scratch_rest[: h * w].reshape(h, w)
        self._warp(tex, t2i, x0, y0, pad_roi, cv2.BORDER_REPLICATE)
        self._warp(alpha, t2i, x0, y0, cover, cv2.BORDER_CONSTANT, 0.0)
        np.subtract(1.0, cover, out=cover_rest)
        out_roi = out[y0:y1, x0:x1]
        cv2.blendLinear(pad_roi, out_roi, cover, cover_rest, dst=out_roi)
