"""Run the Zenoh router until SIGINT/SIGTERM."""

from services.router.settings import RouterSettings
from services.runtime import (
    Bus,
    BusSettings,
    load_settings,
    log_settings,
    open_session,
    parse_args,
    start_logging,
    stop_on_signals,
)


def main() -> int:
    """Route until stopped."""
    parse_args("router")
    settings = load_settings(RouterSettings)
    bus_settings = load_settings(BusSettings).model_copy(
        update={"zenoh_mode": "router", "zenoh_connect": [], "zenoh_listen": settings.listen})
    log = start_logging("router", bus_settings.log_level)
    log_settings(log, settings)
    stop = stop_on_signals()
    with open_session(bus_settings) as session, \
            Bus(session, bus_settings, "router", stop) as bus:
        bus.announce()
        log.info("routing on %s", ", ".join(settings.listen))
        stop.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
