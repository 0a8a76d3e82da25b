"""Tracker settings: the Kalman filter's noise and the status thresholds."""

from __future__ import annotations

from typing import Annotated, ClassVar

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from services.runtime.settings import ServiceSettings

Diag10 = Annotated[list[float], Field(min_length=10, max_length=10)]
Diag5 = Annotated[list[float], Field(min_length=5, max_length=5)]


class TrackerSettings(ServiceSettings):
    """Diagonals of Q, R, P0 (the original implementation's values by default).

    Env ``PADLAND_TRACKER_*``; lists as JSON, e.g.
    ``PADLAND_TRACKER_R_DIAG='[1e-4,1e-4,1e-2,1e-2,1e-2]'``.
    """

    model_config = SettingsConfigDict(env_prefix="PADLAND_TRACKER_", extra="forbid")
    section: ClassVar[str] = "tracker"

    q_diag: Diag10 = [1e-4] * 10
    r_diag: Diag5 = [1e-4, 1e-4, 1e-2, 1e-2, 1e-2]
    p0_diag: Diag10 = [2.0, 2.0, 5.0, 5.0, 5.625] + [1e-3] * 5
    tracking_max_age_s: float = Field(default=0.25, ge=0.0)
    lost_after_s: float = Field(default=1.0, gt=0.0)
    gate_mahalanobis: float | None = Field(default=None, gt=0.0)

    @field_validator("q_diag", "r_diag", "p0_diag")
    @classmethod
    def _positive(cls, value: list[float]) -> list[float]:
        bad = [v for v in value if not v > 0.0]
        if bad:
            raise ValueError(f"covariance diagonals must be > 0, got {bad}")
        return value

    @model_validator(mode="after")
    def _ages_ordered(self) -> TrackerSettings:
        if self.tracking_max_age_s > self.lost_after_s:
            raise ValueError(f"tracking_max_age_s {self.tracking_max_age_s} exceeds "
                             f"lost_after_s {self.lost_after_s}")
        return self
