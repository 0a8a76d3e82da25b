"""``padland up``: run docker-compose.yml's services as local processes and report the landing.

The compose file stays the one declaration of what runs: this reads it, starts each selected
service in dependency order (``padland run X`` becomes ``python -m services.cli run X``) with
the declared environment, waits for each one's liveliness token, follows the landing on the bus,
stops everything and prints (and optionally writes) a summary. A service that dies is named with
its exit code and the end of its log; nothing waits forever.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from schemas import (
    DecodeError,
    GatewayPhase,
    GroundTruth,
    Message,
    ServiceStatus,
    SetpointSent,
    Telemetry,
    TrackState,
    decode,
    keys,
)
from services.launcher.compose import (
    ServiceSpec,
    active,
    load_compose,
    start_order,
    start_waves,
)
from services.launcher.summary import Summary, summarise
from services.runtime import BusSettings, zenoh_config

log = logging.getLogger("padland.up")

READY_TIMEOUT_S = 60.0  # [s] wall time for one service to declare its liveliness token
STOP_TIMEOUT_S = 10.0  # [s] after SIGTERM before SIGKILL
PROGRESS_PERIOD_S = 2.0  # [s] wall time between progress lines
LOG_TAIL_LINES = 15


@dataclass
class UpOptions:
    """What ``padland up`` was asked to do."""

    compose_file: Path
    seed: int = 1
    pad: Path | None = None
    lockstep: bool = True
    summary_path: Path | None = None
    profiles: set[str] = field(default_factory=set)
    log_dir: Path | None = None
    max_sim_time_s: float = 240.0
    timeout_s: float = 600.0
    extra_env: dict[str, str] = field(default_factory=dict)


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def local_command(command: list[str]) -> list[str]:
    """The compose command as a local process: ``padland ...`` runs this interpreter's CLI."""
    if command[0] == "padland":
        return [sys.executable, "-m", "services.cli", *command[1:]]
    return command


class Observer:
    """The launcher's view of the bus: liveliness, ground truth, telemetry, sends, statuses."""

    def __init__(self, session: zenoh.Session, vehicle: str) -> None:
        self.vehicle = vehicle
        self.alive: set[str] = set()
        self.truth: list[GroundTruth] = []
        self.sent: list[SetpointSent] = []
        self.statuses: dict[str, ServiceStatus] = {}
        self.telemetry: Telemetry | None = None
        self.track: TrackState | None = None
        self.landed = threading.Event()
        self.changed = threading.Condition()
        self.rejected = 0
        v = vehicle
        self._subs: list[Any] = [
            session.liveliness().declare_subscriber(keys.all_alive(v), self._on_alive,
                                                    history=True),
            self._sub(session, keys.stream_key(v, keys.GROUND_TRUTH), GroundTruth,
                      self.truth.append),
            self._sub(session, keys.stream_key(v, keys.SETPOINT_SENT), SetpointSent,
                      self.sent.append),
            self._sub(session, keys.stream_key(v, keys.TELEMETRY), Telemetry, self._on_telemetry),
            self._sub(session, keys.stream_key(v, keys.TRACK_STATE), TrackState,
                      lambda m: setattr(self, "track", m)),
            self._sub(session, f"{keys.ROOT}/{v}/*/{keys.STATUS_TOPIC}", ServiceStatus,
                      lambda m: self.statuses.__setitem__(m.service, m)),
        ]

    def _sub(self, session: zenoh.Session, key: str, cls: type[Message],
             sink: Callable[[Any], None]) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = decode(str(sample.key_expr), sample.payload.to_bytes(), cls)
            except DecodeError:
                self.rejected += 1
                return
            sink(msg)
        return session.declare_subscriber(key, on_sample)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        service = str(sample.key_expr).split("/")[2]
        with self.changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(service)
            else:
                self.alive.discard(service)
            self.changed.notify_all()

    def _on_telemetry(self, msg: Telemetry) -> None:
        self.telemetry = msg
        if msg.phase is GatewayPhase.LANDED:
            self.landed.set()

    def wait_alive(self, service: str, timeout_s: float, proc: subprocess.Popen[bytes]) -> str:
        """Wait for a service's token; returns "" when alive, else why not."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while service not in self.alive:
                if proc.poll() is not None:
                    return f"exited with code {proc.returncode} before it was ready"
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return f"not ready (no liveliness token) after {timeout_s:.0f} s"
                self.changed.wait(min(remaining, 0.2))
        return ""

    def close(self) -> None:
        """Undeclare every subscriber (an open callback subscriber hangs the exit)."""
        for sub in self._subs:
            sub.undeclare()


@dataclass
class Running:
    """A started service process and where its output goes."""

    spec: ServiceSpec
    proc: subprocess.Popen[bytes]
    log_path: Path


def _tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join("    " + line for line in text[-lines:])


def _stop_all(running: list[Running]) -> dict[str, int | None]:
    for r in reversed(running):
        if r.proc.poll() is None:
            r.proc.send_signal(signal.SIGTERM)
    codes: dict[str, int | None] = {}
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for r in reversed(running):
        try:
            codes[r.spec.name] = r.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s ignored SIGTERM for %.0f s: killed", r.spec.name, STOP_TIMEOUT_S)
            r.proc.kill()
            codes[r.spec.name] = r.proc.wait()
    return codes


def _progress(obs: Observer, wall0: float) -> str:
    gt = obs.truth[-1] if obs.truth else None
    tel = obs.telemetry
    mode = obs.sent[-1].mode.value if obs.sent else "-"
    return (f"[sim {gt.header.stamp_ns / 1e9 if gt else 0.0:6.1f} s | wall "
            f"{time.monotonic() - wall0:5.1f} s] phase={tel.phase.value if tel else '-':<10} "
            f"mode={tel.flight_mode.value if tel else '-':<12} "
            f"h={gt.height_agl_m if gt else float('nan'):5.2f} m "
            f"track={obs.track.status.value if obs.track else '-':<8} setpoint={mode}")


def up(opts: UpOptions, out: Callable[[str], None] = print) -> int:
    """Run the landing; returns 0 if the vehicle landed, 1 if not, 2 on a configuration error."""
    wall0 = time.monotonic()
    zenoh_port = _free_port(socket.SOCK_STREAM)
    mavlink_port = _free_port(socket.SOCK_DGRAM)
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    # Fresh ports through the file's own ${VAR:-default} variables: two runs never collide.
    variables = {**os.environ, "PADLAND_ZENOH_CONNECT": endpoint,
                 "PADLAND_ROUTER_LISTEN": endpoint,
                 "PADLAND_GATEWAY_MAVLINK_CONNECTION": f"udpin:127.0.0.1:{mavlink_port}",
                 "PADLAND_SIM_MAVLINK_CONNECTION": f"udpout:127.0.0.1:{mavlink_port}"}
    specs = active(load_compose(opts.compose_file, variables), opts.profiles)
    order = start_order(specs)
    overrides = {"PADLAND_SIM_SEED": str(opts.seed),
                 "PADLAND_SIM_LOCKSTEP": "true" if opts.lockstep else "false",
                 "PYTHONUNBUFFERED": "1", **opts.extra_env}
    if opts.pad is not None:
        pad = str(opts.pad.resolve())
        overrides.update(PADLAND_SIM_PAD_PATH=pad, PADLAND_DETECTOR_TEMPLATE_PATH=pad)
    log_dir = opts.log_dir or Path("padland-runs") / time.strftime("%Y%m%d-%H%M%S")
    log_dir.mkdir(parents=True, exist_ok=True)
    vehicle = next((s.environment["PADLAND_VEHICLE"] for s in specs.values()
                    if "PADLAND_VEHICLE" in s.environment), "uav1")
    out(f"padland up: {', '.join(order)} (seed {opts.seed}, "
        f"{'lockstep' if opts.lockstep else 'real time'}, logs in {log_dir})")

    interrupted = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: interrupted.set())
    running: list[Running] = []
    outcome, failed = "", ""
    session = zenoh.open(zenoh_config(BusSettings(vehicle=vehicle, zenoh_connect=[endpoint])))
    observer = Observer(session, vehicle)
    try:
        for wave in start_waves(specs, order):
            # A wave's services depend only on earlier waves: start them together, then wait.
            for name in wave:
                spec = specs[name]
                log_path = log_dir / f"{name}.log"
                with log_path.open("wb") as sink:
                    proc = subprocess.Popen(local_command(spec.command),
                                            env={**os.environ, **spec.environment, **overrides},
                                            stdout=sink, stderr=subprocess.STDOUT,
                                            start_new_session=True)  # our SIGINT is ours alone
                running.append(Running(spec, proc, log_path))
            for r in running[-len(wave):]:
                why = observer.wait_alive(r.spec.name, READY_TIMEOUT_S, r.proc)
                if why:
                    failed, outcome = r.spec.name, f"{r.spec.name} {why}"
                    break
                out(f"  {r.spec.name} ready ({time.monotonic() - wall0:.1f} s)")
            if outcome:
                break
        last_phase, next_progress = None, 0.0
        while not outcome:
            if observer.landed.wait(0.1):
                outcome = "landed"
                break
            if interrupted.is_set():
                outcome = "interrupted"
                break
            dead = next((r for r in running if r.proc.poll() is not None), None)
            if dead is not None:
                failed = dead.spec.name
                outcome = f"{dead.spec.name} exited with code {dead.proc.returncode}"
                break
            tel = observer.telemetry
            if tel is not None and tel.phase is GatewayPhase.FAILED:
                outcome = "gateway reports the mission failed"
                break
            if observer.truth and observer.truth[-1].header.stamp_ns / 1e9 > opts.max_sim_time_s:
                outcome = f"not landed after {opts.max_sim_time_s:.0f} s of sim time"
                break
            if time.monotonic() - wall0 > opts.timeout_s:
                outcome = f"not landed after {opts.timeout_s:.0f} s of wall time"
                break
            now = time.monotonic()
            phase = tel.phase if tel else None
            if phase != last_phase or now >= next_progress:
                out(_progress(observer, wall0))
                last_phase, next_progress = phase, now + PROGRESS_PERIOD_S
        wall_time_s = time.monotonic() - wall0
        out(_progress(observer, wall0))
    finally:
        codes = _stop_all(running)
        signal.signal(signal.SIGINT, previous)
        observer.close()
        session.close()
    if failed:
        r = next(r for r in running if r.spec.name == failed)
        out(f"FAILED: {outcome}; last lines of {r.log_path}:\n{_tail(r.log_path)}")
    for name, code in codes.items():
        if code not in (0, None) and name != failed:
            out(f"note: {name} exited with code {code} at shutdown (log: {log_dir / name}.log)")
    services = {name: {"exit_code": codes.get(name),
                       **({k: getattr(observer.statuses[name], k) for k in
                           ("received", "published", "rejected", "dropped")}
                          | observer.statuses[name].detail if name in observer.statuses else {})}
                for name in order}
    summary: Summary = summarise(
        observer.truth, observer.sent, landed_phase=observer.landed.is_set(), seed=opts.seed,
        wall_time_s=wall_time_s, outcome=outcome, pad=str(opts.pad) if opts.pad else None,
        lockstep=opts.lockstep, services=services)
    data = summary.to_dict()
    out("summary: " + json.dumps({k: v for k, v in data.items() if k != "services"}))
    if opts.summary_path is not None:
        opts.summary_path.parent.mkdir(parents=True, exist_ok=True)
        opts.summary_path.write_text(json.dumps(data, indent=2) + "\n")
        out(f"summary written to {opts.summary_path}")
    return 0 if summary.landed else 1
