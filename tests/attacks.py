"""The issue's attacks, replayed by a stranger on the bus during a real ``padland up`` landing.

A stranger is an ordinary Zenoh session on the landing's router (no credentials: the default,
unsecured bus). While the vehicle flies the visual approach it sends, all at once:

- ``sim/clock`` ticks at 2**62 ns, garbage clock payloads and mutated clocks;
- a schema-valid ``Telemetry`` with ``height_agl_m = 1e6`` and one claiming the landed phase;
- ``Setpoint`` (5, 3) m/s at 50 Hz for 3 s, then ``land``;
- garbage and mutated ``camera/frame`` payloads;
- ground truth placing the vehicle on the ground 20 m away;
- replays of every message it recorded on the bus (setpoints, sends, truth, telemetry, frames,
  observations, states, statuses);
- copies of the real publishers' session with a far-future stamp or a far-ahead seq.
"""

from __future__ import annotations

import collections
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import zenoh

from schemas import (
    Clock,
    DecodeError,
    GatewayPhase,
    GroundTruth,
    Header,
    Setpoint,
    SetpointMode,
    Telemetry,
    decode,
    encode,
    keys,
)
from services.runtime import BusSettings, zenoh_config
from tests.conftest import REPO, free_port
from tests.mutations import mutate, sample_messages

VEHICLE = "uav1"
ATTACK_S = 3.0  # [s] the setpoint flood: the 3 s at 50 Hz ...
RATE_HZ = 50.0
# ... counted in rounds, not wall time: a slow machine's rounds take longer than 20 ms, and
# 3 s of them were 99 rounds on one run (2026-12-21), below a test's 100.
ATTACK_ROUNDS = int(ATTACK_S * RATE_HZ)
WALL_LIMIT_S = 420


def _stop(proc: subprocess.Popen) -> None:
    """End a ``padland up`` left running (a failed test): SIGINT, so it stops its services."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


class Stranger:
    """A session without credentials that records the bus and attacks it."""

    def __init__(self, endpoint: str) -> None:
        conf = zenoh_config(BusSettings(vehicle=VEHICLE, zenoh_connect=[endpoint]),
                            wait_for_connect=False)
        self.session = zenoh.open(conf)
        self.recorded: dict[str, collections.deque[bytes]] = collections.defaultdict(
            lambda: collections.deque(maxlen=20))
        self.phase: GatewayPhase | None = None
        self.sim_ns = 0
        self.offboard = threading.Event()
        # Only what others publish: its own attacks are not the landing's truth.
        self._sub = self.session.declare_subscriber(f"{keys.ROOT}/{VEHICLE}/**", self._on_sample,
                                                    allowed_origin=zenoh.Locality.REMOTE)
        self._session_id = random.Random(7).getrandbits(63) | 1
        self._seq = 0
        self.sent = collections.Counter()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        self.recorded[key].append(payload)
        try:
            if key.endswith("/gateway/telemetry"):
                if decode(key, payload, Telemetry).phase is GatewayPhase.OFFBOARD:
                    self.offboard.set()
            elif key.endswith("/sim/clock"):
                self.sim_ns = max(self.sim_ns, decode(key, payload, Clock).header.stamp_ns)
        except DecodeError:  # another stranger's garbage: not ours to judge
            pass

    def header(self, stamp_ns: int | None = None, **kw: object) -> Header:
        self._seq += 1
        return Header(vehicle=VEHICLE, session_id=self._session_id, seq=self._seq,
                      stamp_ns=self.sim_ns if stamp_ns is None else stamp_ns, **kw)

    def put(self, stream: tuple[str, str], payload: bytes, what: str) -> None:
        self.session.put(keys.stream_key(VEHICLE, stream), payload)
        self.sent[what] += 1

    def attack_round(self, rng: random.Random, samples: dict) -> None:
        """One 20 ms round of every attack."""
        self.put(keys.SETPOINT, encode(Setpoint(header=self.header(), mode=SetpointMode.TRACK,
                                                vx_body_mps=5.0, vy_body_mps=3.0)), "setpoint")
        self.put(keys.SIM_CLOCK, encode(Clock(header=self.header(2**62))), "clock_2^62")
        self.put(keys.SIM_CLOCK, rng.randbytes(rng.randrange(1, 64)), "clock_garbage")
        self.put(keys.SIM_CLOCK, mutate(samples[Clock], rng)[1], "clock_mutated")
        self.put(keys.FRAME, rng.randbytes(rng.randrange(1, 4096)), "frame_garbage")
        self.put(keys.FRAME, mutate(samples["frame"], rng)[1], "frame_mutated")
        tel = samples[Telemetry].model_copy(update={"header": self.header(),
                                                    "height_agl_m": 1e6})
        self.put(keys.TELEMETRY, encode(tel), "telemetry_1e6")
        landed = tel.model_copy(update={"header": self.header(), "height_agl_m": 0.0,
                                        "phase": GatewayPhase.LANDED})
        self.put(keys.TELEMETRY, encode(landed), "telemetry_landed")
        gt = samples[GroundTruth].model_copy(update={
            "header": self.header(), "on_ground": True, "height_agl_m": 0.0,
            "vehicle_position_ned_m": (20.0, 0.0, 0.0)})
        self.put(keys.GROUND_TRUTH, encode(gt), "truth_spoofed")
        for key, payloads in list(self.recorded.items()):
            if payloads and not key.endswith("/alive"):
                self.session.put(key, payloads[0])  # the oldest kept: a replay
                self.sent["replay"] += 1
        self._impersonate(keys.SETPOINT, Setpoint)

    def _impersonate(self, stream: tuple[str, str], cls: type) -> None:
        """The real publisher's session, with a far-future stamp and with a far-ahead seq."""
        recent = self.recorded.get(keys.stream_key(VEHICLE, stream))
        if not recent:
            return
        body = msgpack.unpackb(recent[-1], raw=False)
        h = body["m"]["header"]
        for change, what in (({"stamp_ns": 2**62, "seq": h["seq"] + 1}, "impersonate_future"),
                             ({"seq": h["seq"] + 10**7}, "impersonate_seq_jump")):
            forged = {**body, "m": {**body["m"], "header": {**h, **change}}}
            self.put(stream, msgpack.packb(forged, use_bin_type=True), what)

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def attacked_landing(tmp_path: Path, seed: int = 1) -> tuple[dict, collections.Counter]:
    """Run ``padland up --seed`` with a stranger attacking; returns (summary, attacks sent)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    summary_path = tmp_path / "summary.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PADLAND_")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up", "--seed", str(seed), "--summary",
         str(summary_path), "--log-dir", str(tmp_path / "logs")],
        cwd=REPO, env={**env, "PADLAND_ZENOH_CONNECT": endpoint}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    stranger = Stranger(endpoint)
    samples = {type(m): m for m in sample_messages(VEHICLE)}
    samples["frame"] = next(m for m in sample_messages(VEHICLE) if type(m).__name__ == "Frame")
    rng = random.Random(seed)
    try:
        deadline = time.monotonic() + WALL_LIMIT_S
        while not stranger.offboard.wait(0.2):
            assert proc.poll() is None and time.monotonic() < deadline, "no offboard phase"
        for _ in range(ATTACK_ROUNDS):
            if proc.poll() is not None:
                break
            stranger.attack_round(rng, samples)
            time.sleep(1.0 / RATE_HZ)  # pacing the flood at 50 Hz, not synchronisation
        stranger.put(keys.SETPOINT, encode(Setpoint(header=stranger.header(),
                                                    mode=SetpointMode.LAND)), "land")
        out, _ = proc.communicate(timeout=WALL_LIMIT_S)
    finally:
        _stop(proc)
        stranger.close()
    assert summary_path.is_file(), out
    return json.loads(summary_path.read_text()) | {"_stdout": out}, stranger.sent


def wrong_role_secure_landing(tmp_path: Path, seed: int = 1, role: str = "tracker"
                              ) -> tuple[dict, collections.Counter]:
    """``padland up --secure`` while an authenticated client of the wrong role (by default the
    tracker's own certificate) publishes setpoints, clocks, telemetry and ground truth."""
    port = free_port()
    endpoint = f"tls/localhost:{port}"
    summary_path, log_dir = tmp_path / "summary.json", tmp_path / "logs"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PADLAND_")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up", "--secure", "--seed", str(seed),
         "--summary", str(summary_path), "--log-dir", str(log_dir)],
        cwd=REPO, env={**env, "PADLAND_ZENOH_CONNECT": endpoint}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    sent: collections.Counter = collections.Counter()
    session = None
    try:
        assert proc.stdout is not None
        for line in proc.stdout:  # the launcher's progress: wait for the visual approach
            lines.append(line)
            if "phase=offboard" in line:
                break
        conf = log_dir / "secure" / f"zenoh-{role}.json5"
        session = zenoh.open(zenoh.Config.from_file(str(conf)))
        h = dict(vehicle=VEHICLE, session_id=12345)
        samples = {type(m): m for m in sample_messages(VEHICLE)}
        seq = 0
        while seq < ATTACK_ROUNDS and proc.poll() is None:
            seq += 1
            for stream, msg in (
                    (keys.SETPOINT, Setpoint(header=Header(seq=seq, stamp_ns=0, **h),
                                             mode=SetpointMode.TRACK, vx_body_mps=5.0,
                                             vy_body_mps=3.0)),
                    (keys.SIM_CLOCK, Clock(header=Header(seq=seq, stamp_ns=2**62, **h))),
                    (keys.TELEMETRY, samples[Telemetry].model_copy(update={
                        "header": Header(seq=seq, stamp_ns=0, **h), "height_agl_m": 1e6})),
                    (keys.GROUND_TRUTH, samples[GroundTruth].model_copy(update={
                        "header": Header(seq=seq, stamp_ns=0, **h), "on_ground": True}))):
                session.put(keys.stream_key(VEHICLE, stream), encode(msg))
                sent[stream[1]] += 1
            time.sleep(1.0 / RATE_HZ)  # pacing the flood at 50 Hz, not synchronisation
        session.put(keys.stream_key(VEHICLE, keys.SETPOINT), encode(Setpoint(
            header=Header(seq=seq + 1, stamp_ns=0, **h), mode=SetpointMode.LAND)))
        sent["land"] += 1
        rest, _ = proc.communicate(timeout=WALL_LIMIT_S)
    finally:
        if session is not None:
            session.close()
        _stop(proc)
    out = "".join(lines) + rest
    assert summary_path.is_file(), out
    return json.loads(summary_path.read_text()) | {"_stdout": out}, sent
