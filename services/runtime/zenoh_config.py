"""The one place that turns :class:`BusSettings` into a ``zenoh.Config``."""

from __future__ import annotations

import json

import zenoh

from services.runtime.settings import BusSettings


def zenoh_config(settings: BusSettings) -> zenoh.Config:
    """Build the session configuration.

    A ``zenoh_config_file`` is used as it is (mode, endpoints, TLS, access control all come from
    it). Otherwise: ``zenoh_mode``, explicit ``zenoh_connect``/``zenoh_listen`` endpoints and
    multicast scouting off, so a service never depends on the network it happens to be on.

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
    if settings.zenoh_listen:
        conf.insert_json5("listen/endpoints", json.dumps(settings.zenoh_listen))
    return conf
