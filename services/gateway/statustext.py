"""PX4's STATUSTEXT, kept so the gateway can say why a command was refused.

Pure: texts and times are passed in. PX4 explains refusals only in STATUSTEXT (a COMMAND_ACK has
no reason: "Arming denied: ...", "Preflight Fail: ...", "Failsafe activated"), and sends it only
on links that have seen a HEARTBEAT of type GCS (``Mavlink::is_gcs_connected``; checked on PX4
SIH: an ONBOARD_CONTROLLER client on 14540 gets none), so the gateway's heartbeat is GCS type by
default. Texts longer than 50 characters come in chunks with the same ``id`` and increasing
``chunk_seq``; a chunk shorter than 50 characters ends the text (MAVLink STATUSTEXT rules).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

CHUNK_CHARS = 50
MAV_SEVERITY_WARNING = 4  # this or more severe (lower number) explains a refusal
KEEP = 32


@dataclass(frozen=True)
class StatusText:
    """One complete text from the autopilot."""

    time_s: float
    severity: int
    text: str


class StatusTexts:
    """The newest texts (at most ``KEEP``), chunks joined."""

    def __init__(self) -> None:
        self.texts: deque[StatusText] = deque(maxlen=KEEP)
        self._partial: dict[int, list[str]] = {}

    def add(self, severity: int, text: str | bytes, now_s: float, text_id: int = 0,
            chunk_seq: int = 0) -> StatusText | None:
        """Take one STATUSTEXT; returns the text once complete (None while chunks are missing)."""
        piece = (text.decode("utf-8", "replace") if isinstance(text, bytes) else text)
        piece = piece.split("\x00", 1)[0]
        if text_id == 0:
            done = piece
        else:
            parts = self._partial.setdefault(text_id, [])
            if chunk_seq != len(parts):
                self._partial.pop(text_id, None)  # a chunk was lost: drop the text
                return None
            parts.append(piece)
            if len(piece) >= CHUNK_CHARS:
                return None
            done = "".join(self._partial.pop(text_id))
        out = StatusText(now_s, severity, done.strip())
        self.texts.append(out)
        return out

    def reason_since(self, since_s: float) -> str | None:
        """The newest warning-or-worse text at or after ``since_s`` (why something failed)."""
        for t in reversed(self.texts):
            if t.time_s < since_s:
                break
            if t.severity <= MAV_SEVERITY_WARNING:
                return t.text
        return None
