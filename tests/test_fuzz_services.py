"""Fuzzing the running services: >= 10 000 mutated messages per input key, all survived.

Each payload is a valid message of the key's type with one field broken (tests/mutations.py),
so it passes the envelope and reaches field validation. Every service must count each one as
``rejected:<key>:invalid``, log the rejects at most once per key and period, keep running and
still answer a valid message afterwards.
"""

from __future__ import annotations

import collections
import random
import re
import socket
import time

import zenoh

from schemas import (
    Clock,
    Frame,
    Observation,
    ServiceStatus,
    Setpoint,
    SetpointSent,
    Telemetry,
    TrackState,
    keys,
)
from services.runtime.bus import REJECT_LOG_PERIOD_S
from tests.conftest import free_port, put
from tests.mutations import mutate, sample_messages

PER_KEY = 10_000
# Which service reads which stream (the sim clock is read by all four).
READERS = {keys.FRAME: ["detector"], keys.OBSERVATION: ["tracker"],
           keys.TRACK_STATE: ["controller"], keys.TELEMETRY: ["controller"],
           keys.SETPOINT: ["gateway"],
           keys.SIM_CLOCK: ["detector", "tracker", "controller", "gateway"]}
TYPES = {keys.FRAME: Frame, keys.OBSERVATION: Observation, keys.TRACK_STATE: TrackState,
         keys.TELEMETRY: Telemetry, keys.SETPOINT: Setpoint, keys.SIM_CLOCK: Clock}


def _counter(stream: tuple[str, str]) -> str:
    return f"rejected:{stream[0]}/{stream[1]}:invalid"


def _wait_until_settled(status, count, settle_s: float = 3.0, timeout_s: float = 120.0) -> None:
    """Wait until count() reaches PER_KEY, or has not grown for settle_s (payloads were lost).

    The count comes from the reader's status, published once per status period, so "not grown"
    spans several periods.
    """
    deadline = time.monotonic() + timeout_s
    last, last_change = count(), time.monotonic()
    while last < PER_KEY and time.monotonic() < deadline:
        seen = len(status.messages)
        status.wait_for(lambda m, n=seen: len(m) > n, timeout_s=timeout_s)
        now = count()
        if now > last:
            last, last_change = now, time.monotonic()
        elif time.monotonic() - last_change > settle_s:
            return


def test_fuzzed_inputs_are_counted_and_survived(services, router, peer, recorders) -> None:
    clock = {"PADLAND_CLOCK": "sim"}  # never ticks here: 0 ns, so the 1 s stamps are current
    statuses = {name: recorders.record(keys.status_key(router.vehicle, name), ServiceStatus)
                for name in ("detector", "tracker", "controller", "gateway")}
    observations = recorders.record(keys.OBSERVATION, Observation)
    states = recorders.record(keys.TRACK_STATE, TrackState)
    setpoints = recorders.record(keys.SETPOINT, Setpoint)
    sent = recorders.record(keys.SETPOINT_SENT, SetpointSent)
    procs = {name: services(name, **clock) for name in ("detector", "tracker", "controller")}
    udp = free_port(socket.SOCK_DGRAM)
    procs["gateway"] = services("gateway", PADLAND_GATEWAY_MAVLINK_CONNECTION=
                                f"udpin:127.0.0.1:{udp}", **clock)
    samples = {type(m): m for m in sample_messages(router.vehicle)}
    rng = random.Random(2024)
    kinds: dict[tuple[str, str], collections.Counter] = {}
    t0 = time.monotonic()

    def counted(stream: tuple[str, str], name: str) -> int:
        msgs = statuses[name].messages
        return int(msgs[-1].detail.get(_counter(stream), 0)) if msgs else 0

    for stream, cls in TYPES.items():
        pub = peer.declare_publisher(keys.stream_key(router.vehicle, stream),
                                     congestion_control=zenoh.CongestionControl.BLOCK)
        kinds[stream] = collections.Counter()
        try:
            # Subscriptions propagate asynchronously, so the first payloads may be lost: top up
            # until every reader counted PER_KEY, topping up only once the count stops moving.
            for _ in range(5):
                missing = PER_KEY - min(counted(stream, n) for n in READERS[stream])
                if missing <= 0:
                    break
                for _ in range(missing):
                    kind, payload = mutate(samples[cls], rng)
                    kinds[stream][kind] += 1
                    pub.put(payload)
                for name in READERS[stream]:
                    _wait_until_settled(statuses[name], lambda s=stream, n=name: counted(s, n))
        finally:
            pub.undeclare()
        for name in READERS[stream]:
            assert counted(stream, name) >= PER_KEY, (stream, name)
        assert len(kinds[stream]) >= 6, kinds[stream]  # many kinds of mutation, not one
    elapsed_s = time.monotonic() - t0

    # All alive, and each still does its job with a valid input.
    assert all(p.proc.poll() is None for p in procs.values())
    frame, obs, state, setpoint = (samples[c] for c in (Frame, Observation, TrackState, Setpoint))
    put(peer, router.vehicle, keys.FRAME, frame)
    observations.wait_for(lambda m: m)
    put(peer, router.vehicle, keys.OBSERVATION, obs)
    states.wait_for(lambda m: m)
    put(peer, router.vehicle, keys.TRACK_STATE, state)
    setpoints.wait_for(lambda m: m)
    put(peer, router.vehicle, keys.SETPOINT, setpoint)
    sent.wait_for(lambda m: m)

    # Rejects were logged at most once per key and period, not once per payload.
    for name, proc in procs.items():
        code, out = proc.stop()
        assert code == 0, out[-3000:]
        per_key = collections.Counter(re.findall(r"rejected on (\S+) \(", out))
        for key, lines in per_key.items():
            assert lines <= 2 + elapsed_s / REJECT_LOG_PERIOD_S, (name, key, lines)
