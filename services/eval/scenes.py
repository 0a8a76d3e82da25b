"""Rendered test scenes with ground truth for the vision evaluation. Pure (numbers and arrays).

A scene is a camera pose over the pad (height, relative yaw, offset across the field of view)
and a photometric condition (lighting, blur, noise). Frames come from the sim's own renderer
(:class:`services.sim.camera_model.Renderer`); the truth comes from projecting the pad's known
corners and centre through the same camera (:func:`pad_corners_px`, :func:`project`), with
the contract's definitions of the observation (DESIGN.md; ``schemas/angles.py``):

* centroid: the image of the pad's centre;
* O_w: mean length of the texture's top (TL->TR) and bottom (BL->BR) edges, O_h: mean of the
  left (TL->BL) and right (TR->BR) edges;
* theta: direction of the texture's x axis in the image, folded into [-pi/4, pi/4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.sim.camera_model import Renderer, corners_theta_rad, pad_corners_px, project

FAR_AWAY_M = 1.0e4  # [m] north of the camera: where the pad is put for pad-free frames


@dataclass(frozen=True)
class Photometric:
    """A lighting / optics / sensor condition applied to a rendered frame.

    Attributes:
        name: label used in the report.
        gain: multiplies the intensities (1 nominal, < 1 darker: low light).
        offset: added after the gain [grey levels].
        blur_sigma_px: Gaussian blur (defocus / motion) standard deviation [px]; 0 for none.
        noise_sigma: additive Gaussian sensor noise standard deviation [grey levels]; 0: none.
    """

    name: str
    gain: float = 1.0
    offset: float = 0.0
    blur_sigma_px: float = 0.0
    noise_sigma: float = 0.0


NOMINAL = Photometric("nominal")
CONDITIONS = (
    NOMINAL,
    Photometric("dim", gain=0.45),
    # Low light: a quarter of the light, the sensor's gain raised, so its noise is too.
    Photometric("low_light", gain=0.22, noise_sigma=3.0),
    Photometric("bright", gain=1.5, offset=20.0),  # overexposed, highlights clip
    Photometric("blur", blur_sigma_px=2.0),
    Photometric("noise", noise_sigma=8.0),
)


def apply_photometric(image: np.ndarray, effect: Photometric,
                      rng: np.random.Generator) -> np.ndarray:
    """The frame as the camera would deliver it under ``effect``.

    Order: blur (optics), gain and offset (light, exposure), additive noise (sensor), then
    rounding and clipping to 8 bits.

    Args:
        image: uint8 (H, W) or (H, W, 3); not modified.
        effect: the condition.
        rng: source of the sensor noise.

    Returns:
        A new uint8 array of the same shape.
    """
    if (effect.gain, effect.offset, effect.blur_sigma_px, effect.noise_sigma) == (1, 0, 0, 0):
        return image.copy()
    out = image.astype(np.float32)
    if effect.blur_sigma_px > 0.0:
        out = cv2.GaussianBlur(out, (0, 0), effect.blur_sigma_px)
    out = out * np.float32(effect.gain) + np.float32(effect.offset)
    if effect.noise_sigma > 0.0:
        out += rng.normal(0.0, effect.noise_sigma, out.shape).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class PadTruth:
    """The observation the detector should report, from the projected pad.

    Attributes:
        corners_px: TL, TR, BR, BL of the pad texture in the image, shape (4, 2) [px].
        centroid_px: the image of the pad's centre, shape (2,) [px].
        width_px: O_w [px].
        height_px: O_h [px].
        theta_rad: folded orientation [rad].
    """

    corners_px: np.ndarray
    centroid_px: np.ndarray
    width_px: float
    height_px: float
    theta_rad: float

    def z(self) -> np.ndarray:
        """[x_c, y_c, O_w, O_h, theta], shape (5,)."""
        return np.array([self.centroid_px[0], self.centroid_px[1], self.width_px,
                         self.height_px, self.theta_rad])


@dataclass(frozen=True)
class Scene:
    """One camera pose over the pad and one photometric condition.

    Attributes:
        height_m: camera height above the pad [m].
        vehicle_yaw_rad: vehicle yaw [rad].
        pad_yaw_rad: pad bearing [rad].
        pad_north_east_m: pad position relative to the vehicle (north, east) [m].
        effect: the photometric condition.
        pad_in_scene: False for a pad-free frame (the pad is moved far away).
        seed: seed of this frame's sensor noise.
    """

    height_m: float
    vehicle_yaw_rad: float
    pad_yaw_rad: float
    pad_north_east_m: tuple[float, float]
    effect: Photometric = NOMINAL
    pad_in_scene: bool = True
    seed: int = 0

    @property
    def relative_yaw_deg(self) -> float:
        """Pad bearing minus vehicle yaw, in [0, 360) [deg]."""
        return math.degrees(self.pad_yaw_rad - self.vehicle_yaw_rad) % 360.0


def vehicle_position(height_m: float) -> np.ndarray:
    """The camera at ``height_m`` above the origin (NED, ground at z = 0), shape (3,) [m]."""
    return np.array([0.0, 0.0, -float(height_m)])


def pad_position(scene: Scene) -> np.ndarray:
    """The pad's centre (NED) for the scene, shape (3,) [m]."""
    if not scene.pad_in_scene:
        return np.array([FAR_AWAY_M, 0.0, 0.0])
    return np.array([scene.pad_north_east_m[0], scene.pad_north_east_m[1], 0.0])


def truth_for(renderer: Renderer, vehicle_pos_ned: np.ndarray, vehicle_yaw_rad: float,
              pad_pos_ned: np.ndarray, pad_yaw_rad: float) -> PadTruth | None:
    """The observation truth for a pose, or None if the pad is not in front of the camera."""
    corners = pad_corners_px(vehicle_pos_ned, vehicle_yaw_rad, pad_pos_ned, pad_yaw_rad,
                             renderer.pad_size_m, renderer.mounting, renderer.intrinsics)
    if corners is None:
        return None
    centre = project(pad_pos_ned[None], vehicle_pos_ned, vehicle_yaw_rad, renderer.mounting,
                     renderer.intrinsics)[0]
    tl, tr, br, bl = corners
    width_px = 0.5 * float(np.linalg.norm(tr - tl) + np.linalg.norm(br - bl))
    height_px = 0.5 * float(np.linalg.norm(bl - tl) + np.linalg.norm(br - tr))
    return PadTruth(corners, centre, width_px, height_px, corners_theta_rad(corners))


def in_image(truth: PadTruth, width_px: int, height_px: int) -> bool:
    """Whether all four corners are inside the image."""
    c = truth.corners_px
    return bool(np.all((c[:, 0] >= 0) & (c[:, 0] <= width_px) & (c[:, 1] >= 0)
                       & (c[:, 1] <= height_px)))


def render_scene(renderer: Renderer, scene: Scene) -> tuple[np.ndarray, PadTruth | None]:
    """Render a scene.

    Returns:
        (BGR uint8 frame, a new array; the truth, None for a pad-free frame).
    """
    pos = vehicle_position(scene.height_m)
    pad = pad_position(scene)
    frame = renderer.render(pos, scene.vehicle_yaw_rad, pad, scene.pad_yaw_rad)
    frame = apply_photometric(frame, scene.effect, np.random.default_rng(scene.seed))
    truth = truth_for(renderer, pos, scene.vehicle_yaw_rad, pad, scene.pad_yaw_rad) \
        if scene.pad_in_scene else None
    return frame, truth


def max_offset_m(height_m: float, pad_size_m: float, renderer: Renderer) -> tuple[float, float]:
    """How far the pad's centre can move along image x and y and stay wholly in view [m].

    Uses the pad's half-diagonal, so any yaw fits; 0 when even the centred pad does not fit.
    """
    intr = renderer.intrinsics
    half_diag_m = pad_size_m / math.sqrt(2.0)
    half_w_m = height_m * intr.cx_px / intr.fx_px
    half_h_m = height_m * intr.cy_px / intr.fy_px
    return max(0.0, half_w_m - half_diag_m), max(0.0, half_h_m - half_diag_m)


def offset_north_east(renderer: Renderer, height_m: float, vehicle_yaw_rad: float,
                      fx: float, fy: float) -> tuple[float, float]:
    """The pad's (north, east) for an offset of the camera's view.

    ``(fx, fy)`` in [-1, 1] are fractions of the room along the image x and y axes (see
    :func:`max_offset_m`), for the default x right / y back mounting.
    """
    room_x_m, room_y_m = max_offset_m(height_m, renderer.pad_size_m, renderer)
    right_m, back_m = fx * room_x_m, fy * room_y_m
    forward_m = -back_m
    c, s = math.cos(vehicle_yaw_rad), math.sin(vehicle_yaw_rad)
    # [north; east] = R' [forward; right]
    return (c * forward_m - s * right_m, s * forward_m + c * right_m)


@dataclass(frozen=True)
class GridSpec:
    """The evaluation grid.

    Attributes:
        heights_m: camera heights [m].
        yaws_deg: pad yaws relative to the vehicle (a full turn) [deg].
        offsets: (fx, fy) offsets across the field of view, fractions of the room.
        photometric_yaw_step: for conditions other than nominal, every n-th yaw only.
        conditions: photometric conditions.
        pad_free_frames: number of pad-free frames.
    """

    heights_m: tuple[float, ...] = (0.5, 1.0, 2.0, 3.5, 5.0, 6.5, 8.0)
    yaws_deg: tuple[float, ...] = tuple(7.0 + 60.0 * k for k in range(6))
    offsets: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.7, -0.5))
    photometric_yaw_step: int = 2
    conditions: tuple[Photometric, ...] = CONDITIONS
    pad_free_frames: int = 500


QUICK_GRID = GridSpec(heights_m=(1.0, 3.5, 8.0), yaws_deg=(7.0, 142.0),
                      offsets=((0.0, 0.0),), photometric_yaw_step=2,
                      conditions=(NOMINAL, CONDITIONS[2]), pad_free_frames=10)


def grid_scenes(renderer: Renderer, spec: GridSpec, seed: int = 0) -> list[Scene]:
    """The pad scenes of the grid (every height x yaw x offset x condition)."""
    rng = np.random.default_rng(seed)
    scenes = []
    for effect in spec.conditions:
        step = 1 if effect == NOMINAL else spec.photometric_yaw_step
        for h in spec.heights_m:
            for yaw_deg in spec.yaws_deg[::step]:
                for fx, fy in spec.offsets:
                    vehicle_yaw = float(rng.uniform(0.0, 2.0 * math.pi))
                    scenes.append(Scene(
                        height_m=h, vehicle_yaw_rad=vehicle_yaw,
                        pad_yaw_rad=vehicle_yaw + math.radians(yaw_deg),
                        pad_north_east_m=offset_north_east(renderer, h, vehicle_yaw, fx, fy),
                        effect=effect, seed=int(rng.integers(2**31))))
    return scenes


def pad_free_scenes(spec: GridSpec, seed: int = 1) -> list[Scene]:
    """Pad-free frames: random heights (0.5-8 m), yaws and conditions over the ground."""
    rng = np.random.default_rng(seed)
    scenes = []
    for _ in range(spec.pad_free_frames):
        effect = spec.conditions[int(rng.integers(len(spec.conditions)))]
        scenes.append(Scene(
            height_m=float(rng.uniform(0.5, 8.0)),
            vehicle_yaw_rad=float(rng.uniform(0.0, 2.0 * math.pi)), pad_yaw_rad=0.0,
            pad_north_east_m=(0.0, 0.0), effect=effect, pad_in_scene=False,
            seed=int(rng.integers(2**31))))
    return scenes


@dataclass(frozen=True)
class HoverPose:
    """One frame of a hover sequence: the stamp and the camera pose."""

    stamp_s: float
    vehicle_pos_ned: np.ndarray
    vehicle_yaw_rad: float


def hover_sequence(seed: int, height_m: float = 3.5, duration_s: float = 4.0,
                   rate_hz: float = 20.0, sway_m: float = 0.15,
                   yaw_sway_rad: float = math.radians(5.0)) -> list[HoverPose]:
    """A hovering camera's poses: slow sinusoidal sway in position, height and yaw.

    The periods (2.5-6 s) and phases are drawn from ``seed``.
    """
    rng = np.random.default_rng(seed)
    periods_s = rng.uniform(2.5, 6.0, size=4)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=4)
    yaw0 = float(rng.uniform(0.0, 2.0 * math.pi))
    poses = []
    for k in range(int(round(duration_s * rate_hz))):
        t = k / rate_hz
        w = 2.0 * math.pi * t / periods_s + phases
        pos = np.array([sway_m * math.sin(w[0]), sway_m * math.sin(w[1]),
                        -height_m + 0.3 * sway_m * math.sin(w[2])])
        poses.append(HoverPose(t, pos, yaw0 + yaw_sway_rad * math.sin(w[3])))
    return poses
