"""Shared fixtures: a Zenoh router on a free loopback port, peers, and service processes.

Services under test run as real processes over Zenoh on loopback (multicast scouting off);
readiness is awaited through their liveliness tokens, never through sleeps.
"""

from __future__ import annotations

import itertools
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from schemas import Message, decode, encode, keys
from services.runtime import BusSettings, zenoh_config

REPO = Path(__file__).resolve().parents[1]
VEHICLE = "test1"
READY_TIMEOUT_S = 30.0  # [s] generous: two slow cores, cold imports of cv2/zenoh
MATCH_TIMEOUT_S = 5.0  # [s] for a put's subscriber; a test may also publish to no one
# A 160x120 sim camera for tests that fly only MAVLink (cheaper frames), as a scenario override
SMALL_CAMERA = '{"camera.width_px": 160, "camera.height_px": 120}'


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port the OS says is free on 127.0.0.1 now."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Router:
    """An in-process Zenoh router plus the settings a peer needs to reach it."""

    endpoint: str
    session: zenoh.Session
    vehicle: str = VEHICLE

    def bus_settings(self, **overrides: object) -> BusSettings:
        return BusSettings(vehicle=self.vehicle, zenoh_connect=[self.endpoint],
                           status_period_s=0.2, **overrides)

    def env(self, **extra: str) -> dict[str, str]:
        """Environment for a service process joining this router."""
        env = {k: v for k, v in os.environ.items() if not k.startswith("PADLAND_")}
        env.update(PADLAND_VEHICLE=self.vehicle, PADLAND_ZENOH_CONNECT=self.endpoint,
                   PADLAND_STATUS_PERIOD_S="0.2", PYTHONUNBUFFERED="1")
        env.update(extra)
        return env


@pytest.fixture
def router() -> Iterator[Router]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = BusSettings(zenoh_mode="router", zenoh_connect=[], zenoh_listen=[endpoint])
    session = zenoh.open(zenoh_config(settings))
    try:
        yield Router(endpoint, session)
    finally:
        session.close()


@pytest.fixture
def peer(router: Router) -> Iterator[zenoh.Session]:
    """A test-side peer session connected to the router."""
    session = zenoh.open(zenoh_config(router.bus_settings()))
    try:
        yield session
    finally:
        session.close()


@dataclass
class Recorder:
    """Collects decoded messages from one key; wait_for() blocks on a condition, not a sleep."""

    key: str
    cls: type[Message]
    messages: list[Message] = field(default_factory=list)
    rejected: int = 0
    _cond: threading.Condition = field(default_factory=threading.Condition)

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(self.key, sample.payload.to_bytes(), self.cls)
        except ValueError:
            with self._cond:
                self.rejected += 1
            return
        with self._cond:
            self.messages.append(msg)
            self._cond.notify_all()

    def wait_for(self, predicate, timeout_s: float = READY_TIMEOUT_S):
        """Wait until predicate(messages) is truthy; return its value or fail the test."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                value = predicate(self.messages)
                if value:
                    return value
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    pytest.fail(f"timed out after {timeout_s} s waiting on {self.key} "
                                f"({len(self.messages)} messages)")
                # Re-evaluate periodically too: a predicate may act (e.g. publish) each round.
                self._cond.wait(min(remaining, 0.1))

    def wait_count(self, n: int, timeout_s: float = READY_TIMEOUT_S) -> list[Message]:
        return self.wait_for(lambda m: m[:n] if len(m) >= n else None, timeout_s)


class Recorders:
    """Subscriptions owned by a test; all undeclared at teardown (else exit hangs)."""

    def __init__(self, session: zenoh.Session, vehicle: str) -> None:
        self.session = session
        self.vehicle = vehicle
        self._subs: list[object] = []

    def record(self, key_or_stream: str | tuple[str, str], cls: type[Message]) -> Recorder:
        key = (key_or_stream if isinstance(key_or_stream, str)
               else keys.stream_key(self.vehicle, key_or_stream))
        rec = Recorder(key, cls)
        self._subs.append(self.session.declare_subscriber(key, rec.on_sample))
        return rec

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()  # type: ignore[attr-defined]


@pytest.fixture
def recorders(peer: zenoh.Session, router: Router) -> Iterator[Recorders]:
    recs = Recorders(peer, router.vehicle)
    try:
        yield recs
    finally:
        recs.close()


def wait_alive(session: zenoh.Session, vehicle: str, service: str,
               timeout_s: float = READY_TIMEOUT_S, proc: subprocess.Popen | None = None) -> None:
    """Block until ``service``'s liveliness token is visible (or its process died)."""
    key = keys.alive_key(vehicle, service)
    seen = threading.Event()
    sub = session.liveliness().declare_subscriber(
        key, lambda s: seen.set() if s.kind == zenoh.SampleKind.PUT else None, history=True)
    try:
        deadline = time.monotonic() + timeout_s
        while not seen.wait(0.1):
            if proc is not None and proc.poll() is not None:
                out = proc.stdout.read() if proc.stdout else ""
                pytest.fail(f"{service} exited with {proc.returncode} before ready:\n{out}")
            if time.monotonic() > deadline:
                pytest.fail(f"{service} not alive after {timeout_s} s")
    finally:
        sub.undeclare()


class ServiceProcess:
    """A service started as ``python -m services.<name>`` with its output captured."""

    def __init__(self, name: str, env: dict[str, str], args: list[str] | None = None) -> None:
        self.name = name
        self.proc = subprocess.Popen(
            [sys.executable, "-m", f"services.{name}", *(args or [])], cwd=REPO, env=env,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def stop(self, timeout_s: float = 15.0) -> tuple[int, str]:
        """SIGTERM, wait for a clean exit; returns (exit code, output)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
            pytest.fail(f"{self.name} did not exit within {timeout_s} s of SIGTERM:\n{out}")
        return self.proc.returncode, out


@pytest.fixture
def services(router: Router, peer: zenoh.Session) -> Iterator:
    """Start services as processes and wait until each is alive; all stopped at teardown."""
    started: list[ServiceProcess] = []

    def start(name: str, args: list[str] | None = None, **env: str) -> ServiceProcess:
        svc = ServiceProcess(name, router.env(**env), args)
        started.append(svc)
        wait_alive(peer, router.vehicle, name, proc=svc.proc)
        return svc

    try:
        yield start
    finally:
        for svc in reversed(started):
            if svc.proc.stdout is not None and not svc.proc.stdout.closed:
                code, out = svc.stop()
                # Shown by pytest only if the test failed: what the service said until then.
                print(f"--- {svc.name} (exit {code}) ---\n{out[-4000:]}")


TEST_SESSION_ID = secrets.randbits(63) or 1  # the test process as one publisher session
_test_seq = itertools.count(1)


def put(session: zenoh.Session, vehicle: str, stream: tuple[str, str], msg: Message) -> None:
    """Publish one encoded message on a stream of ``vehicle`` as a well-behaved publisher.

    Receivers reject replays (services/runtime/guard.py), so a header without a session id
    gets this test process's session and the next of one strictly increasing sequence.
    """
    header = msg.header  # type: ignore[attr-defined]
    if header.session_id == 0:
        header = header.model_copy(update={"session_id": TEST_SESSION_ID, "seq": next(_test_seq)})
        msg = msg.model_copy(update={"header": header})
    publisher = session.declare_publisher(keys.stream_key(vehicle, stream))
    try:
        wait_matched(publisher)
        publisher.put(encode(msg))
    finally:
        publisher.undeclare()


def wait_matched(publisher: zenoh.Publisher, timeout_s: float = MATCH_TIMEOUT_S) -> bool:
    """Wait until ``publisher`` has a subscriber; False if none came within ``timeout_s``.

    A service's liveliness token may reach this session before its subscriptions do (they
    travel separately through the router), and a put before then would be dropped here. A test
    that sends one message and waits for the answer hung for 30 s on CI (2026-12-21), cause
    not found; this rules that one out.
    """
    if publisher.matching_status.matching:
        return True
    matched = threading.Event()
    listener = publisher.declare_matching_listener(
        lambda status: matched.set() if status.matching else None)
    try:
        return publisher.matching_status.matching or matched.wait(timeout_s)
    finally:
        listener.undeclare()
