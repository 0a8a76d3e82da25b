"""Detector settings."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from services.runtime.settings import ServiceSettings


class DetectorSettings(ServiceSettings):
    """Feature detector and homography parameters (env ``PADLAND_DETECTOR_*``)."""

    model_config = SettingsConfigDict(env_prefix="PADLAND_DETECTOR_", extra="forbid")
    section: ClassVar[str] = "detector"

    template_path: Path | None = None  # None: the project's default pad
    # Which backend finds the pad (services/detector/backends.py); `method` is the feature
    # backend's keypoint method.
    backend: Literal["feature", "direct", "global", "fiducial", "auto"] = "auto"
    method: Literal["sift", "orb"] = "sift"
    ratio: float = Field(default=0.75, gt=0.0, lt=1.0)
    min_matches: int = Field(default=8, ge=4)
    min_inliers: int = Field(default=8, ge=4)
    ransac_reproj_px: float = Field(default=4.0, gt=0.0)
    max_features: int = Field(default=0, ge=0)
    sift_contrast_threshold: float = Field(default=0.08, gt=0.0, lt=1.0)
    robust_method: Literal["magsac", "ransac"] = "magsac"
    min_area_frac: float = Field(default=0.0005, gt=0.0)
    max_area_frac: float = Field(default=16.0, gt=0.0)
    max_aspect: float = Field(default=3.0, ge=1.0)
    min_interior_angle_deg: float = Field(default=50.0, ge=0.0, lt=90.0)
    norm: Literal["l2", "l1"] = "l2"  # SIFT descriptor distance; l1 is the paper's (V-A)
    matcher: Literal["bf", "flann"] = "bf"
    template_max_side_px: int = Field(default=640, ge=64)
    roi_margin_frac: float = Field(default=0.6, ge=0.0)
    track_pad_px: float = Field(default=120.0, ge=32.0)
    direct_min_correlation: float = Field(default=0.8, gt=0.0, lt=1.0)
    global_min_correlation: float = Field(default=0.8, gt=0.0, lt=1.0)
    fiducial_dictionary: str = "DICT_APRILTAG_36h11"
    fiducial_ids: tuple[int, ...] = ()  # empty: every marker found in the template
    prior_max_age_s: float = Field(default=0.5, gt=0.0)  # older tracker states are not used
    # The pad's side [m] (None: unknown). With the vehicle's height (telemetry: the rangefinder
    # when it has a reading, else the autopilot's height) it bounds the pad's apparent side to
    # side_band x its pinhole value (backends.expected_sides_px): nothing of another size is
    # searched for or accepted. A bright blob on the grass can pass for a tiny plain pad; at
    # the height it was seen from, the pad is several times larger. Measured over 50 in-process
    # landings (5 pads incl. an unseen one; default, windy, elevated-pad, far-start, moving;
    # 68807 detections matching the truth): the side was 0.575-1.922x the band's centre (0.1 %
    # and 99.9 % at 0.77 and 1.69; 1.92 on the elevated pad, the rangefinder reading the ground
    # beside it). A raised pad without a rangefinder is larger still: widen the band or set
    # pad_size_m to null.
    pad_size_m: float | None = Field(default=1.0, gt=0.0, le=50.0)
    side_band: tuple[float, float] = (0.45, 2.5)
    telemetry_max_age_s: float = Field(default=0.5, gt=0.0)  # older telemetry bounds nothing
    # [s] wall; in lockstep, the longest wait for the telemetry of the frame's instant (as the
    # controller's telemetry_wait_s), so that the bound, hence the run, repeats. 0 in flight.
    telemetry_wait_s: float = Field(default=0.0, ge=0.0)
    # [s] wall; longest wait for the tracker's state derived from the previous observation
    # before detecting without it (then no more waiting until the tracker is heard again).
    # 0 in flight; padland up sets 0.5 in lockstep, where that state always comes first.
    prior_wait_s: float = Field(default=0.0, ge=0.0)
    # ``auto`` only: acquisitions (35-170 ms) on a worker thread, so that no frame's observation
    # waits for one (services/detector/background.py). padland up turns it off in lockstep,
    # where a run must repeat and so cannot depend on when a thread finishes.
    background_acquisition: bool = True

    @field_validator("side_band")
    @classmethod
    def _band_around_one(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 0.0 < v[0] < 1.0 < v[1]:
            raise ValueError(f"side_band must be (low, high) with 0 < low < 1 < high, got {v}")
        return v
