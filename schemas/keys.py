"""Key expressions: ``padland/<vehicle>/<service>/<topic>``."""

from __future__ import annotations

import re

ROOT = "padland"
_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")

# (service, topic) of every data stream. The sim publishes FRAME in the camera's place.
FRAME = ("camera", "frame")
OBSERVATION = ("detector", "observation")
TRACK_STATE = ("tracker", "state")
SETPOINT = ("controller", "setpoint")
TELEMETRY = ("gateway", "telemetry")
SETPOINT_SENT = ("gateway", "sent")
GROUND_TRUTH = ("sim", "ground_truth")
SIM_CLOCK = ("sim", "clock")

STATUS_TOPIC = "status"
ALIVE_TOPIC = "alive"


def key(vehicle: str, service: str, topic: str) -> str:
    """Build ``padland/<vehicle>/<service>/<topic>``.

    Raises:
        ValueError: if a part is empty or has characters other than letters, digits, ``_``, ``-``.
    """
    for name, part in (("vehicle", vehicle), ("service", service), ("topic", topic)):
        if not _ID.match(part):
            raise ValueError(f"{name} {part!r} must match {_ID.pattern}")
    return f"{ROOT}/{vehicle}/{service}/{topic}"


def stream_key(vehicle: str, stream: tuple[str, str]) -> str:
    """Key of a data stream such as :data:`FRAME` for this vehicle."""
    return key(vehicle, *stream)


def status_key(vehicle: str, service: str) -> str:
    """Key on which a service publishes its :class:`~schemas.messages.ServiceStatus`."""
    return key(vehicle, service, STATUS_TOPIC)


def alive_key(vehicle: str, service: str) -> str:
    """Key of a service's liveliness token."""
    return key(vehicle, service, ALIVE_TOPIC)


def all_alive(vehicle: str) -> str:
    """Key expression matching every service's liveliness token of a vehicle."""
    key(vehicle, "x", "x")  # validates the vehicle id
    return f"{ROOT}/{vehicle}/*/{ALIVE_TOPIC}"
