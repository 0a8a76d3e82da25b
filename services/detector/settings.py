"""Detector settings."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.runtime.settings import ServiceSettings


class DetectorSettings(ServiceSettings):
    """Feature detector and homography parameters (env ``PADLAND_DETECTOR_*``)."""

    model_config = SettingsConfigDict(env_prefix="PADLAND_DETECTOR_", extra="forbid")
    section: ClassVar[str] = "detector"

    template_path: Path | None = None  # None: the project's default pad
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
