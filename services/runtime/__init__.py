"""The small runtime every service shares: bus, clock, settings and ``__main__`` helpers.

Services never import each other; they share only :mod:`schemas` and this package.
"""

from services.runtime.bus import Bus, Counters, Publisher, Received, Subscription
from services.runtime.clock import (
    Clock,
    SimClock,
    WallClock,
    lockstep_behind,
    lockstep_instant_ns,
)
from services.runtime.service import (
    load_settings,
    log_settings,
    parse_args,
    start_logging,
    start_service,
    stop_on_signals,
)
from services.runtime.settings import BusSettings, ServiceSettings
from services.runtime.zenoh_config import open_session, zenoh_config

__all__ = [
    "Bus", "BusSettings", "Clock", "Counters", "Publisher", "Received", "ServiceSettings",
    "SimClock", "Subscription", "WallClock", "load_settings", "lockstep_behind",
    "lockstep_instant_ns", "log_settings", "parse_args", "open_session", "start_logging",
    "start_service", "stop_on_signals", "zenoh_config",
]
