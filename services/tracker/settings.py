"""Tracker settings: the Kalman filter's noise, the gate and the status thresholds."""

from __future__ import annotations

from typing import Annotated, ClassVar

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from services.runtime.settings import ServiceSettings
from services.tracker.track import GATE_CHI2, P0_RATE_STD, Q_ACCEL, R_STD, REINIT_AFTER_REJECTIONS

Five = Annotated[list[float], Field(min_length=5, max_length=5)]


class TrackerSettings(ServiceSettings):
    """The filter's noise as standard deviations and spectral densities, in true units.

    Order of every list: x_c, y_c, O_w, O_h, theta. Env ``PADLAND_TRACKER_*``; lists as JSON,
    e.g. ``PADLAND_TRACKER_R_STD='[0.5,0.5,0.5,0.5,0.004]'``. Defaults are the values measured
    by ``padland eval vision`` (:mod:`services.tracker.track`).

    Attributes:
        r_std: observation noise, one standard deviation [px x4, rad]; R = diag(r_std^2).
        q_accel: white-noise acceleration spectral densities [px^2/s^3 x4, rad^2/s^3].
        p0_rate_std: rate uncertainty at (re-)initialisation [px/s x4, rad/s]; the quantities
            start with r_std.
        gate_chi2: chi-square gate on y' S^-1 y (5 degrees of freedom; 20.515 is the 0.999
            quantile); null disables it.
        reinit_after_rejections: consecutive gated-out observations that re-initialise.
    """

    model_config = SettingsConfigDict(env_prefix="PADLAND_TRACKER_", extra="forbid")
    section: ClassVar[str] = "tracker"

    r_std: Five = list(R_STD)
    q_accel: Five = list(Q_ACCEL)
    p0_rate_std: Five = list(P0_RATE_STD)
    tracking_max_age_s: float = Field(default=0.25, ge=0.0)
    lost_after_s: float = Field(default=1.0, gt=0.0)
    gate_chi2: float | None = Field(default=GATE_CHI2, gt=0.0)
    reinit_after_rejections: int = Field(default=REINIT_AFTER_REJECTIONS, ge=1)

    @field_validator("r_std", "p0_rate_std")
    @classmethod
    def _positive(cls, value: list[float]) -> list[float]:
        bad = [v for v in value if not v > 0.0]
        if bad:
            raise ValueError(f"standard deviations must be > 0, got {bad}")
        return value

    @field_validator("q_accel")
    @classmethod
    def _non_negative(cls, value: list[float]) -> list[float]:
        bad = [v for v in value if not v >= 0.0]
        if bad:
            raise ValueError(f"spectral densities must be >= 0, got {bad}")
        return value

    @model_validator(mode="after")
    def _ages_ordered(self) -> TrackerSettings:
        if self.tracking_max_age_s > self.lost_after_s:
            raise ValueError(f"tracking_max_age_s {self.tracking_max_age_s} exceeds "
                             f"lost_after_s {self.lost_after_s}")
        return self
