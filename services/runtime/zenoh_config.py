"""The one place that turns :class:`BusSettings` into a ``zenoh.Config`` and opens the session."""

from __future__ import annotations

import json
import logging
import re
import sys

import zenoh

from services.runtime.settings import BusSettings

EXIT_BUS_ERROR = 2  # like a configuration error: the endpoint or Zenoh config given is wrong
log = logging.getLogger("padland.bus")

# [ms] the retry period of a session opened before its router: 50 ms, then 1.5x up to 0.5 s
CONNECT_RETRY_BEFORE_ROUTER = {"period_init_ms": 50, "period_max_ms": 500,
                               "period_increase_factor": 1.5}


def zenoh_config(settings: BusSettings, wait_for_connect: bool = True) -> zenoh.Config:
    """Build the session configuration.

    A ``zenoh_config_file`` is used as it is (mode, endpoints, TLS, access control all come from
    it). Otherwise: ``zenoh_mode``, explicit ``zenoh_connect``/``zenoh_listen`` endpoints and
    multicast scouting off, so a service never depends on the network it happens to be on.

    With ``wait_for_connect`` (services), a peer or client keeps trying its connect endpoints for
    ``connect_timeout_s`` and then fails to open rather than running alone, unconnected, for
    ever; without it (``padland up``'s observer, opened before its router) it opens at once and
    connects whenever the endpoint appears, retrying every 50-500 ms.

    Raises:
        zenoh.ZError: if the file cannot be read or a value is rejected by Zenoh.
    """
    if settings.zenoh_config_file is not None:
        return zenoh.Config.from_file(str(settings.zenoh_config_file))
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.zenoh_mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if settings.zenoh_connect:
        conf.insert_json5("connect/endpoints", json.dumps(settings.zenoh_connect))
        if wait_for_connect and settings.zenoh_mode != "router":
            timeout_ms = int(settings.connect_timeout_s * 1000)
            conf.insert_json5("connect/timeout_ms", json.dumps({settings.zenoh_mode: timeout_ms}))
            conf.insert_json5("connect/exit_on_failure", json.dumps({settings.zenoh_mode: True}))
        elif settings.zenoh_mode == "client":
            conf.insert_json5("connect/timeout_ms", json.dumps({"client": -1}))
            conf.insert_json5("connect/exit_on_failure", json.dumps({"client": False}))
        if not wait_for_connect:
            # Opened before its router: Zenoh retries after 1, 2, 4, 4 ... s by default, so the
            # router, up 0.5 s after it starts, was seen only 2-3 s later.
            conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY_BEFORE_ROUTER))
    if settings.zenoh_listen:
        conf.insert_json5("listen/endpoints", json.dumps(settings.zenoh_listen))
    return conf


def zenoh_problem(exc: Exception) -> str:
    """Zenoh's error text without the Rust source location it appends."""
    return re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(exc)).strip()


def open_session(settings: BusSettings) -> zenoh.Session:
    """Open the service's Zenoh session; on failure print one line and exit with status 2.

    Fails when none of the connect endpoints answers within ``connect_timeout_s`` (peer and
    client), when a listen endpoint cannot be bound, or when the Zenoh config file is missing
    or invalid.
    """
    try:
        return zenoh.open(zenoh_config(settings))
    except zenoh.ZError as exc:
        if settings.zenoh_config_file is not None:
            where = f"Zenoh config file {settings.zenoh_config_file}"
        else:
            where = (f"{settings.zenoh_mode}, connect {','.join(settings.zenoh_connect) or '-'}"
                     f", listen {','.join(settings.zenoh_listen) or '-'}, waited "
                     f"{settings.connect_timeout_s:g} s")
        print(f"cannot open the Zenoh session ({where}): {zenoh_problem(exc)}; check "
              "PADLAND_ZENOH_CONNECT / PADLAND_ZENOH_CONFIG_FILE and that the router runs",
              file=sys.stderr)
        raise SystemExit(EXIT_BUS_ERROR) from None
