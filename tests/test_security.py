"""The secured bus over real Zenoh TLS on loopback: who may connect, who may publish what.

A deployment from :func:`services.launcher.secure.write_deployment` (its own CA, one
certificate per role, the router's access rules) is started as a real router; the parties are
real Zenoh sessions with the generated configs. Truth: the role table of the issue (only the
controller publishes setpoints, only the gateway telemetry, only the sim clock and ground
truth), not the generated rules.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from schemas import keys
from services.launcher.secure import Deployment, example_configs, write_deployment
from services.runtime import BusSettings, zenoh_config
from tests.conftest import REPO, free_port

VEHICLE = "uav1"
ROLES = ("sim", "detector", "tracker", "controller", "gateway")
REFUSED_WITHIN_S = 3.0  # [s] connect timeout given to the refused parties
RIGHTFUL = {keys.SETPOINT: "controller", keys.TELEMETRY: "gateway", keys.SIM_CLOCK: "sim",
            keys.GROUND_TRUTH: "sim", keys.FRAME: "sim", keys.TRACK_STATE: "tracker"}
INTRUDER = "tracker"  # authenticated, reads none of READERS' subscriptions in this test
READERS = {keys.SETPOINT: "gateway", keys.TELEMETRY: "controller", keys.SIM_CLOCK: "gateway",
           keys.GROUND_TRUTH: "observer", keys.FRAME: "detector", keys.TRACK_STATE: "controller"}


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Deployment]:
    d = write_deployment(tmp_path_factory.mktemp("secure") / "certs",
                         f"tls/localhost:{free_port()}", VEHICLE, ROLES)
    router = zenoh.open(zenoh.Config.from_file(str(d.config("router"))))
    try:
        yield d
    finally:
        router.close()


def _open(deployment: Deployment, role: str, **changes: object) -> zenoh.Session:
    conf = json.loads(deployment.config(role).read_text())
    tls = conf["transport"]["link"]["tls"]
    for k, v in changes.items():
        if v is None:
            tls.pop(k, None)
        else:
            tls[k] = v
    if changes:  # a refused party: it gives up after REFUSED_WITHIN_S, not the deployment's 10 s
        conf["connect"]["timeout_ms"] = {conf["mode"]: int(REFUSED_WITHIN_S * 1000)}
    path = deployment.directory / f"trial-{role}-{len(changes)}-{time.monotonic_ns()}.json5"
    path.write_text(json.dumps(conf))
    return zenoh.open(zenoh.Config.from_file(str(path)))


def test_private_keys_are_private(deployment: Deployment) -> None:
    for role in (*ROLES, "router", "observer"):
        assert deployment.key(role).stat().st_mode & 0o077 == 0, role
    assert deployment.directory.stat().st_mode & 0o077 == 0


def test_strangers_without_credentials_cannot_connect(deployment: Deployment,
                                                      tmp_path: Path) -> None:
    port = deployment.endpoint.rsplit(":", 1)[1]
    # Plain TCP to the TLS port: refused.
    plain = BusSettings(vehicle=VEHICLE, zenoh_mode="client",
                        zenoh_connect=[f"tcp/127.0.0.1:{port}"],
                        connect_timeout_s=REFUSED_WITHIN_S)
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(plain))
    # TLS without a client certificate: refused.
    with pytest.raises(zenoh.ZError):
        _open(deployment, "gateway", connect_private_key=None, connect_certificate=None)
    # A certificate from another authority (a stranger's own CA): refused.
    other = write_deployment(tmp_path / "other", deployment.endpoint, VEHICLE, ["controller"])
    with pytest.raises(zenoh.ZError):
        _open(deployment, "controller", connect_private_key=str(other.key("controller")),
              connect_certificate=str(other.certificate("controller")))


def test_only_the_rightful_publisher_reaches_the_readers(deployment: Deployment) -> None:
    sessions = {role: _open(deployment, role) for role in {*RIGHTFUL.values(), *READERS.values()}}
    got: dict[tuple[str, str], list[bytes]] = {s: [] for s in RIGHTFUL}
    cond = threading.Condition()
    subs = []

    def sink(stream: tuple[str, str]):
        def on_sample(sample: zenoh.Sample) -> None:
            with cond:
                got[stream].append(sample.payload.to_bytes())
                cond.notify_all()
        return on_sample

    try:
        for stream, reader in READERS.items():
            subs.append(sessions[reader].declare_subscriber(keys.stream_key(VEHICLE, stream),
                                                            sink(stream)))
        # The rightful publishers until every reader hears them (subscriptions reach the
        # router asynchronously)...
        deadline = time.monotonic() + 20
        with cond:
            while not all(got.values()):
                assert time.monotonic() < deadline, {s: len(v) for s, v in got.items()}
                for stream, publisher in RIGHTFUL.items():
                    sessions[publisher].put(keys.stream_key(VEHICLE, stream), b"rightful")
                cond.wait(0.1)
            # ...then an authenticated party of the wrong role on every key, each followed by
            # the rightful publisher's marker on the same key; wait for every marker.
            for stream, publisher in RIGHTFUL.items():
                key = keys.stream_key(VEHICLE, stream)
                for _ in range(20):
                    if publisher != INTRUDER:
                        sessions[INTRUDER].put(key, b"intruder")
                sessions[publisher].put(key, b"marker")
            while not all(b"marker" in v for v in got.values()):
                assert time.monotonic() < deadline + 20, {s: set(v) for s, v in got.items()}
                cond.wait(0.1)
        assert {s: set(v) for s, v in got.items()} == {s: {b"rightful", b"marker"}
                                                       for s in RIGHTFUL}
        # A role may not even subscribe to what it does not read: the detector hears no
        # setpoints, though the controller publishes them.
        heard: list[bytes] = []
        spy = sessions["detector"].declare_subscriber(keys.stream_key(VEHICLE, keys.SETPOINT),
                                                      lambda s: heard.append(b"x"))
        subs.append(spy)
        marker: list[bytes] = []
        probe = sessions["gateway"].declare_subscriber(
            keys.stream_key(VEHICLE, keys.SETPOINT), lambda s: marker.append(b"x"))
        subs.append(probe)
        deadline = time.monotonic() + 10
        while len(marker) < 20 and time.monotonic() < deadline:
            sessions["controller"].put(keys.stream_key(VEHICLE, keys.SETPOINT), b"rightful")
            time.sleep(0.05)  # pacing the probe, not synchronisation: marker is awaited
        assert len(marker) >= 20 and heard == []
    finally:
        for sub in subs:
            sub.undeclare()
        for s in sessions.values():
            s.close()


def test_shipped_example_configs_are_what_the_generator_writes() -> None:
    shipped = {p.name: p.read_text() for p in (REPO / "deploy" / "zenoh").glob("*.json5")}
    assert shipped == example_configs()
    for text in shipped.values():  # each one is a config Zenoh itself accepts
        conf = json.loads(text)
        assert conf["transport"]["link"]["tls"]["enable_mtls"] is True
    router = json.loads(shipped["router.json5"])["access_control"]
    assert router["default_permission"] == "deny"
    # The flight set: the camera, not a sim, owns the frames.
    publish = {r["id"]: r["key_exprs"] for r in router["rules"] if r["id"].endswith("-publish")}
    assert "padland/uav1/camera/frame" in publish["camera-publish"]
    assert all("padland/uav1/controller/setpoint" not in keys_
               for rid, keys_ in publish.items() if rid != "controller-publish")


def test_padland_secure_writes_a_deployment(tmp_path: Path) -> None:
    out = tmp_path / "dep"
    proc = subprocess.run([sys.executable, "-m", "services.cli", "secure", str(out),
                           "--endpoint", "tls/127.0.0.1:7447", "--role", "detector"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.glob("zenoh-*.json5")) == [
        "zenoh-detector.json5", "zenoh-observer.json5", "zenoh-router.json5"]
    assert not list(out.glob("ca.key"))  # the CA's key is not kept: no one can issue more
    again = subprocess.run([sys.executable, "-m", "services.cli", "secure", str(out)],
                           cwd=REPO, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "not empty" in again.stderr
