"""``padland up``: run docker-compose.yml's services as local processes and report the landing.

The compose file stays the one declaration of what runs: this reads it, starts each selected
service in dependency order (``padland run X`` becomes ``python -m services.cli run X``) with
the declared environment, waits for each one's liveliness token, follows the landing on the bus,
stops everything and prints (and optionally writes) a summary. A service that dies is named with
its exit code and the end of its log; nothing waits forever.

No orphans: SIGINT, SIGTERM and SIGHUP end the run like a failure (services stopped, summary
written), an exception does too (``finally``), and each service is told the launcher's pid
(``PADLAND_LAUNCHER_PID``) so the kernel stops it if the launcher dies any other way (SIGKILL).

Supervision: a service that exits, or (if its policy restarts it) stops publishing its status
for ``hung_after_s`` (then it is killed), is started again if its compose ``restart:`` policy
says so, after a back-off
(doubling from ``BACKOFF_FIRST_S``), at most ``restart_budget`` times (or compose's
``on-failure:N``). Every restart is listed in the summary with its cause. Any other death ends
the run as before.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import re
import shutil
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
from services.controller.settings import camera_env, pad_env
from services.launcher.compose import (
    ComposeError,
    ServiceSpec,
    active,
    load_compose,
    start_order,
    start_waves,
)
from services.launcher.preflight import PreflightError, check_settings
from services.launcher.secure import OBSERVER, write_deployment
from services.launcher.summary import Summary, describe_exit, summarise
from services.runtime import BusSettings, zenoh_config
from services.runtime.guard import InputGuard, decode_reason, reject_counter
from services.runtime.service import LAUNCHER_PID_ENV, stop_with_launcher
from services.runtime.settings import split_endpoints
from services.sim.scenario import scenario
from services.sim.settings import SimSettings

log = logging.getLogger("padland.up")

READY_TIMEOUT_S = 60.0  # [s] wall time for one service to declare its liveliness token
STOP_TIMEOUT_S = 10.0  # [s] after SIGTERM before SIGKILL
PROGRESS_PERIOD_S = 2.0  # [s] wall time between progress lines
LOG_TAIL_LINES = 15
SECURE_DIR = "secure"  # under the log directory: this run's keys, certificates, Zenoh configs
LOCKSTEP_PRIOR_WAIT_S = 0.5  # [s] wall; the detector's wait for the previous frame's state,
# and the controller's for the telemetry of a state's instant
LOCKSTEP_START_WAIT_S = 3.0  # [s] wall; the sim's wait at time 0 for the gateway's lockstep
MISSION_FAILED = "gateway reports the mission failed"
EXIT_BAD_INPUT = 2  # a service refused its configuration: padland up exits 2 as well
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
BACKOFF_FIRST_S = 0.5  # [s] wall time before the first restart of a service
BACKOFF_MAX_S = 8.0  # [s] the back-off doubles per restart up to this


# Against a real PX4 SIH (unless set in the environment): the controller settings measured best
# there (docs/px4.md). PX4 flies its estimated velocity, off SIH's truth by 0.12-0.30 m/s for
# seconds; the velocity observer cancels that over the pad, the touchdown stays in OFFBOARD
# (AUTO.LAND would fly the drifting estimate); a pad lost after it overfilled the view is
# searched for again instead of landed on blind (``land_when_overfilled``, now off by default
# everywhere). OFFBOARD landings, 7 runs: 0.39-15.3 cm; 5 more with PX4_SIH_PARAM_DEFAULTS:
# 0.5-6.3 cm.
PX4_SIH_CONTROLLER_DEFAULTS = {
    "PADLAND_CONTROLLER_VELOCITY_OBSERVER": "true",
    "PADLAND_CONTROLLER_VELOCITY_OBSERVER_TAU_S": "0.1",
    "PADLAND_CONTROLLER_TOUCHDOWN": "offboard",
    "PADLAND_CONTROLLER_TOUCHDOWN_DESCENT_MPS": "1.0",
}


# The gateway against PX4 SIH (unless set in the environment): PX4 climbs to the takeoff
# altitude in its own height estimate, which on SIH wanders up to ~1 m from the truth. With the
# stand-in's 0.5 m tolerance a takeoff to 4 m that PX4 finished at a true 3.1 m, its local z
# reading 2.8 m above home, never counted as done and the gateway failed after 30 s (one full
# suite run of 2026-12-21); 3 of 24 LANDING_TARGET runs that day waited 25-45 s for it.
PX4_SIH_GATEWAY_DEFAULTS = {
    "PADLAND_GATEWAY_TAKEOFF_TOLERANCE_M": "1.5",
}


# PX4 parameters for SIH (unless set in the environment), passed to the launcher as
# PX4_PARAM_<NAME> (../shared/px4-sitl/px4-sih applies them after the airframe; a launcher of
# your own may read them too). This build's SIH adds IMU noise while the motors run: HIGHRES_IMU
# read an accelerometer sigma of 0.36-0.79 / 1.2-2.7 m/s^2 (x / y) armed, 0.1-0.2 / 0.2-0.5 off,
# while EKF2 assumes 0.35 m/s^2 and 0.015 rad/s. With the defaults PX4's yaw estimate ran
# 4-49 deg off SIH's truth in flight and its position wandered; a precision land on perfect
# targets (SIH's truth) ended 0.12-0.61 m off (9 runs, mean 0.40 m). With these (the
# parameters' maxima), yaw stayed within 6 deg and 16 such landings ended 0.03-0.36 m off
# (mean 0.16 m). SIH draws that noise per step, so stepping it (and the IMU) at 1 kHz instead
# of 250 Hz averages 4x as many samples into each EKF2 update: PX4's velocity error in hover
# fell from 0.13-0.18 to 0.08-0.09 m/s rms and 8 such landings ended 0.03-0.13 m off (mean
# 0.07 m), for ~10 % more of one core (px4 29 % vs 19 % in hover). docs/px4.md, "PX4 SIH's
# estimator".
PX4_SIH_PARAM_DEFAULTS = {
    "PX4_PARAM_EKF2_ACC_NOISE": "1.0",
    "PX4_PARAM_EKF2_GYR_NOISE": "0.1",
    "PX4_PARAM_IMU_GYRO_RATEMAX": "1000",  # SIH steps at min(IMU_GYRO_RATEMAX, IMU_INTEG_RATE)
    "PX4_PARAM_IMU_INTEG_RATE": "1000",
}


@dataclass
class UpOptions:
    """What ``padland up`` was asked to do."""

    compose_file: Path
    seed: int = 1
    scenario: str | None = None  # the sim's scenario (None: the sim's default)
    pad: Path | None = None
    lockstep: bool = True
    summary_path: Path | None = None
    profiles: set[str] = field(default_factory=set)
    log_dir: Path | None = None
    max_sim_time_s: float = 240.0
    timeout_s: float = 600.0
    pad_radius_m: float | None = None  # landed_on_pad radius; None: half the pad's side
    secure: bool = False  # mutual TLS and access control with throw-away certificates
    # Join the router already at PADLAND_ZENOH_CONNECT (another run's: a second vehicle on one
    # Zenoh network) instead of starting one.
    join: bool = False
    extra_env: dict[str, str] = field(default_factory=dict)
    # Called with the launcher's session and the vehicle id once the session is open; returns
    # the function that undoes it (called before the session closes). ``padland bench`` uses it
    # to watch the bus while the services run.
    session_hook: Callable[[zenoh.Session, str], Callable[[], None]] | None = None
    # "stand-in": the sim's PX4 stand-in. "px4-sih": a real PX4 SITL (SIH) started with
    # ``px4_launcher`` (start N / stop N); the sim only renders its true state.
    autopilot: str = "stand-in"
    px4_launcher: Path | None = None

    record_path: Path | None = None  # MCAP recording of every key (None: no recording)
    image_format: str = "raw"  # frames in the recording: raw, png or jpeg
    out_dir: Path | None = None  # recording, summary and plots of the run
    restart_budget: int = 3  # restarts per service at most (compose's on-failure:N wins)
    hung_after_s: float = 10.0  # [s] wall time without a status before a service is hung

    def recording(self) -> Path | None:
        """Where the run is recorded: ``record_path``, else ``out_dir/run.mcap`` with --out."""
        if self.record_path is not None:
            return self.record_path
        return self.out_dir / "run.mcap" if self.out_dir is not None else None


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def pick_px4_instance(opts: UpOptions) -> int:
    """A PX4 SITL instance N whose UDP 14540+N and 19410+N are unused.

    Raises:
        ComposeError: no launcher, or no free instance.
    """
    launcher = opts.px4_launcher
    if launcher is None or not launcher.is_file():
        raise ComposeError(f"--autopilot px4-sih needs a PX4 SITL launcher (--px4-launcher), got "
                           f"{str(launcher)!r}")
    instance = next((n for n in range(1, 10) if _udp_free(14540 + n) and _udp_free(19410 + n)),
                    None)
    if instance is None:
        raise ComposeError("no free PX4 instance: UDP 14541-14549 / 19411-19419 all in use")
    return instance


def start_px4(opts: UpOptions, instance: int, out: Callable[[str], None]) -> None:
    """Start PX4 SITL (SIH) instance N with the launcher, after the services are ready.

    Then the sim's camera takes PX4's first true state, on the ground, as its origin.

    Raises:
        ComposeError: PX4 did not start.
    """
    launcher = opts.px4_launcher
    env = {**PX4_SIH_PARAM_DEFAULTS, **os.environ, "PX4_CLEAN": "1"}
    proc = subprocess.run([str(launcher), "start", str(instance)], capture_output=True, text=True,
                          timeout=120, env=env)
    if proc.returncode != 0:
        raise ComposeError(f"{launcher} start {instance} failed: {proc.stdout}{proc.stderr}")
    out(f"  PX4 SIH instance {instance} ready: offboard link UDP {14540 + instance}, "
        f"true state UDP {19410 + instance}")


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def router_endpoint(requested: str | None, secure: bool = False) -> str:
    """Where ``padland up``'s router listens: ``PADLAND_ZENOH_CONNECT`` if given, else a free port.

    Raises:
        PreflightError: if the variable is not one ``tcp/<host>:<port>`` endpoint
            (``tls/localhost:<port>`` or ``tls/127.0.0.1:<port>`` with ``--secure``).
    """
    protocol = "tls" if secure else "tcp"
    if not requested:
        host = "localhost" if secure else "127.0.0.1"
        return f"{protocol}/{host}:{_free_port(socket.SOCK_STREAM)}"
    endpoints = split_endpoints(requested)
    hosts = r"(localhost|127\.0\.0\.1)" if secure else r"[^:/\s]+"
    if len(endpoints) != 1 or not re.fullmatch(rf"{protocol}/{hosts}:\d{{1,5}}", endpoints[0]):
        raise PreflightError(f"PADLAND_ZENOH_CONNECT={requested!r}: padland up runs its own "
                             f"router there, so it must be one {protocol}/<host>:<port> "
                             f"endpoint{' on localhost' if secure else ''} (or unset it for a "
                             "free port)")
    return str(endpoints[0])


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
        self.rejects: collections.Counter[str] = collections.Counter()  # reject_counter() names
        # Replays and foreign publishers must not reach the statistics (no clock: no time check).
        self._guard = InputGuard(vehicle, max_time_jump_s=1.0, session_takeover_s=2.0)
        self._guard_lock = threading.Lock()
        self.status_seen: dict[str, float] = {}  # service -> wall (monotonic) of its last status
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
                      self._on_status),
        ]

    def _sub(self, session: zenoh.Session, key: str, cls: type[Message],
             sink: Callable[[Any], None]) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = decode(str(sample.key_expr), sample.payload.to_bytes(), cls)
            except DecodeError as exc:
                msg, reason = None, decode_reason(exc)
            with self._guard_lock:
                if msg is not None:
                    reason = self._guard.check(str(sample.key_expr), msg.header,  # type: ignore[attr-defined]
                                               None, time.monotonic())
                if reason is not None:
                    self.rejected += 1
                    self.rejects[reject_counter(str(sample.key_expr), reason)] += 1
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

    def _on_status(self, msg: ServiceStatus) -> None:
        self.statuses[msg.service] = msg
        self.status_seen[msg.service] = time.monotonic()

    def _on_telemetry(self, msg: Telemetry) -> None:
        self.telemetry = msg
        if msg.phase is GatewayPhase.LANDED:
            self.landed.set()

    def wait_alive(self, service: str, timeout_s: float, proc: subprocess.Popen[bytes],
                   interrupted: threading.Event) -> str:
        """Wait for a service's token; returns "" when alive, else why not."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while service not in self.alive:
                if interrupted.is_set():
                    return "not ready when the launcher was interrupted"
                if proc.poll() is not None:
                    return f"{describe_exit(proc.returncode)} before it was ready"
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
    restarts: int = 0
    restart_due: float | None = None  # monotonic time of a scheduled restart
    started_at: float = field(default_factory=time.monotonic)


@dataclass
class Restart:
    """One restart, for the summary."""

    service: str
    cause: str
    wall_s: float  # since the launcher started
    sim_s: float | None  # sim time of the newest ground truth then
    backoff_s: float


def _tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join("    " + line for line in text[-lines:])


def peak_rss_mb(pid: int) -> float | None:
    """A process's peak resident set size (VmHWM in /proc/<pid>/status) [MB]; None if unknown."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return round(int(line.split()[1]) / 1024.0, 1)  # kB -> MB
    except (OSError, ValueError, IndexError):
        return None
    return None


def _stop_all(running: list[Running]) -> dict[str, int | None]:
    """SIGTERM every service, the router last.

    The others' final statuses (their counters in the summary) then still have a way to the
    launcher while they exit.
    """
    codes: dict[str, int | None] = {}
    for wave in ([r for r in reversed(running) if r.spec.name != "router"],
                 [r for r in running if r.spec.name == "router"]):
        for r in wave:
            if r.proc.poll() is None:
                r.proc.send_signal(signal.SIGCONT)  # a frozen (SIGSTOP) service must see it
                r.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for r in wave:
            try:
                codes[r.spec.name] = r.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s ignored SIGTERM for %.0f s: killed", r.spec.name,
                            STOP_TIMEOUT_S)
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


class Launcher:
    """Starts, watches and restarts the service processes of one run (main thread only).

    Every process is started from the thread that created the launcher: the kernel's
    parent-death signal follows the thread that forked, so it must live as long as the run.
    """

    def __init__(self, opts: UpOptions, env_of: dict[str, dict[str, str]], log_dir: Path,
                 observer: Observer, out: Callable[[str], None], wall0: float) -> None:
        self.opts = opts
        self.env_of = env_of  # each service's whole environment
        self.log_dir = log_dir
        self.observer = observer
        self.out = out
        self.wall0 = wall0
        self.running: list[Running] = []
        self.restarts: list[Restart] = []

    def start(self, spec: ServiceSpec, restarts: int = 0) -> Running:
        """Start one service, its output appended to its log.

        A restarted one gets ``PADLAND_RESTARTS`` (how often it was restarted).
        """
        log_path = self.log_dir / f"{spec.name}.log"
        env = self.env_of[spec.name]
        if restarts:
            env = {**env, "PADLAND_RESTARTS": str(restarts)}
        with log_path.open("ab") as sink:
            proc = subprocess.Popen(local_command(spec.command), env=env,
                                    stdout=sink, stderr=subprocess.STDOUT,
                                    start_new_session=True)  # our SIGINT is ours alone
        r = Running(spec, proc, log_path)
        self.running.append(r)
        return r

    def _budget(self, r: Running) -> int:
        limit = r.spec.restart.max_restarts
        return self.opts.restart_budget if limit is None else limit

    def _schedule(self, r: Running, cause: str) -> bool:
        """Plan a restart of ``r`` if its policy and budget allow; False if not."""
        if r.restarts >= self._budget(r):
            return False
        backoff_s = min(BACKOFF_MAX_S, BACKOFF_FIRST_S * 2 ** r.restarts)
        r.restart_due = time.monotonic() + backoff_s
        truth = self.observer.truth
        self.restarts.append(Restart(
            r.spec.name, cause, round(time.monotonic() - self.wall0, 3),
            round(truth[-1].header.stamp_ns / 1e9, 3) if truth else None, backoff_s))
        self.out(f"  {r.spec.name} {cause}: restart {r.restarts + 1}/{self._budget(r)} in "
                 f"{backoff_s:.1f} s")
        return True

    def supervise(self) -> tuple[str, str]:
        """One round: restart what is due, detect deaths and hangs.

        Returns:
            ("", "") while the run can go on, else (failed service, why the run ends).
        """
        now = time.monotonic()
        for r in list(self.running):
            if r.restart_due is not None:
                if now >= r.restart_due:
                    self.running.remove(r)
                    again = self.start(r.spec, r.restarts + 1)
                    again.restarts = r.restarts + 1
                    self.observer.status_seen.pop(r.spec.name, None)
                continue
            code = r.proc.poll()
            cause = ""
            if code is not None:
                cause = describe_exit(code)
            elif r.spec.restart.restarts_after(None):  # only what a restart can heal
                seen = self.observer.status_seen.get(r.spec.name)
                # Hung only while others are heard: a silent bus (router gone) is not a hang.
                heard = max(self.observer.status_seen.values(), default=0.0)
                if (seen is not None and now - seen > self.opts.hung_after_s
                        and now - heard < self.opts.hung_after_s):
                    cause = f"hung (no status for {now - seen:.1f} s): killed"
                    r.proc.kill()
                    r.proc.wait()
                    code = None
            if not cause:
                continue
            if r.spec.restart.restarts_after(code) and self._schedule(r, cause):
                continue
            if r.spec.restart.restarts_after(code):
                cause += f" (restart budget of {self._budget(r)} used)"
            return r.spec.name, f"{r.spec.name} {cause}"
        return "", ""


def sim_scenario_name(opts: UpOptions) -> str:
    """The name of the scenario the sim will fly.

    ``opts.scenario``, else ``PADLAND_SIM_SCENARIO`` from ``opts.extra_env``, else from the
    environment, else the sim's default.
    """
    return (opts.scenario or opts.extra_env.get("PADLAND_SIM_SCENARIO")
            or os.environ.get("PADLAND_SIM_SCENARIO")
            or SimSettings.model_fields["scenario"].default)


def sim_world(opts: UpOptions) -> Any:
    """The scenario the sim will fly, with its overrides.

    ``PADLAND_SIM_SCENARIO_OVERRIDES`` from ``opts.extra_env``, else from the environment.

    Raises:
        ValueError: an unknown scenario or a bad override (the settings check names it).
    """
    raw = (opts.extra_env.get("PADLAND_SIM_SCENARIO_OVERRIDES")
           or os.environ.get("PADLAND_SIM_SCENARIO_OVERRIDES") or "{}")
    try:
        overrides = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise ValueError(f"PADLAND_SIM_SCENARIO_OVERRIDES is not JSON: {exc}") from None
    if not isinstance(overrides, dict):
        raise ValueError("PADLAND_SIM_SCENARIO_OVERRIDES must be a JSON object")
    return scenario(sim_scenario_name(opts), overrides)


def scenario_camera_env(opts: UpOptions) -> dict[str, str]:
    """The services' settings that must match the scenario the sim will fly.

    The controller's and gateway's camera (tilt compensation for a body-fixed camera, its
    position on the body), and the pad's side for the detector (the sizes it accepts) and the
    controller (the height from the pad's size). The scenario is the one the sim gets:
    ``opts.scenario``, else ``PADLAND_SIM_SCENARIO`` from ``opts.extra_env`` (``padland eval
    landing --through-services`` passes it so), else from the environment, else the sim's
    default, with its overrides. A variable the caller set (environment or ``extra_env``) is
    kept.
    """
    try:
        world = sim_world(opts)
    except ValueError:
        return {}  # the settings check names it
    env = {**camera_env(world.camera), **pad_env(world.pad)}
    return {k: v for k, v in env.items() if k not in opts.extra_env}


def up(opts: UpOptions, out: Callable[[str], None] = print) -> int:
    """Run the landing; returns 0 if the vehicle landed, 1 if not, 2 on a configuration error."""
    from services.recorder.record import Recorder  # mcap, foxglove: only when recording

    wall0 = time.monotonic()
    if opts.join and (opts.secure or not os.environ.get("PADLAND_ZENOH_CONNECT")):
        raise PreflightError("--join needs PADLAND_ZENOH_CONNECT, the router to join (the "
                             "endpoint another padland up listens on), and no --secure")
    endpoint = router_endpoint(os.environ.get("PADLAND_ZENOH_CONNECT"), opts.secure)
    mavlink_port = _free_port(socket.SOCK_DGRAM)
    # Fresh ports through the file's own ${VAR:-default} variables: two runs never collide.
    variables = {**os.environ, "PADLAND_ZENOH_CONNECT": endpoint,
                 "PADLAND_ROUTER_LISTEN": endpoint,
                 "PADLAND_GATEWAY_MAVLINK_CONNECTION": f"udpin:127.0.0.1:{mavlink_port}",
                 "PADLAND_SIM_MAVLINK_CONNECTION": f"udpout:127.0.0.1:{mavlink_port}"}
    px4 = pick_px4_instance(opts) if opts.autopilot == "px4-sih" else None
    if px4 is not None:
        variables["PADLAND_GATEWAY_MAVLINK_CONNECTION"] = f"udpin:127.0.0.1:{14540 + px4}"
        for key, value in {**PX4_SIH_CONTROLLER_DEFAULTS, **PX4_SIH_GATEWAY_DEFAULTS}.items():
            if key not in os.environ and key not in opts.extra_env:
                opts.extra_env[key] = value
        opts.extra_env.update(
            PADLAND_SIM_POSE_SOURCE="px4_sih", PADLAND_SIM_LOCKSTEP="false",
            PADLAND_SIM_HIL_STATE_CONNECTION=f"udpin:127.0.0.1:{19410 + px4}",
            PADLAND_GATEWAY_TARGET_SYSTEM=str(px4 + 1), PADLAND_GATEWAY_SIM_LOCKSTEP="false")
    specs = active(load_compose(opts.compose_file, variables), opts.profiles)
    if opts.join:
        specs.pop("router", None)  # the other run's router carries this vehicle's keys too
    order = start_order(specs)
    overrides = {"PADLAND_SIM_SEED": str(opts.seed),
                 "PADLAND_SIM_LOCKSTEP": "true" if opts.lockstep else "false",
                 "PYTHONUNBUFFERED": "1", LAUNCHER_PID_ENV: str(os.getpid()), **opts.extra_env}
    if opts.lockstep and px4 is None and "PADLAND_SIM_LOCKSTEP" not in opts.extra_env:
        # In lockstep the tracker's state for frame k always precedes frame k + 1: the detector
        # waits for it, so its prior, hence the landing, repeats; the controller and the
        # detector likewise wait for the telemetry of the frame's instant (the sim sends it;
        # it bounds the detector's pad size and drives the controller); the detector acquires in
        # line (a worker's finishing time would change the run); and the sim publishes no
        # frame (in real time) before its gateway has engaged lockstep. No message is dropped
        # on a full send queue: a lost frame would stall the sim and change the run.
        for var, value in (("PADLAND_DETECTOR_PRIOR_WAIT_S", LOCKSTEP_PRIOR_WAIT_S),
                           ("PADLAND_DETECTOR_BACKGROUND_ACQUISITION", "false"),
                           ("PADLAND_CONTROLLER_TELEMETRY_WAIT_S", LOCKSTEP_PRIOR_WAIT_S),
                           ("PADLAND_DETECTOR_TELEMETRY_WAIT_S", LOCKSTEP_PRIOR_WAIT_S),
                           ("PADLAND_ZENOH_CONGESTION_CONTROL", "block"),
                           ("PADLAND_SIM_LOCKSTEP_START_WAIT_S", LOCKSTEP_START_WAIT_S)):
            if var not in os.environ:
                overrides[var] = str(value)
    if opts.scenario is not None:
        overrides["PADLAND_SIM_SCENARIO"] = opts.scenario
    try:
        # The gateway takes off to the start height of the scenario the sim flies.
        if "PADLAND_GATEWAY_START_ALTITUDE_M" not in {**os.environ, **opts.extra_env}:
            overrides["PADLAND_GATEWAY_START_ALTITUDE_M"] = str(sim_world(opts).start.height_m)
    except ValueError:
        pass  # an unknown scenario: the settings check names it
    overrides.update(scenario_camera_env(opts))
    if opts.pad is not None:
        pad = str(opts.pad.resolve())
        overrides.update(PADLAND_SIM_PAD_PATH=pad, PADLAND_DETECTOR_TEMPLATE_PATH=pad)
    env_of = {name: {**os.environ, **spec.environment, **overrides}
              for name, spec in specs.items()}
    log_dir = opts.log_dir or (opts.out_dir / "logs" if opts.out_dir else
                               Path("padland-runs") / time.strftime("%Y%m%d-%H%M%S"))
    vehicle = next((s.environment["PADLAND_VEHICLE"] for s in specs.values()
                    if "PADLAND_VEHICLE" in s.environment), "uav1")
    deployment = None
    if opts.secure:
        # Throw-away CA, one certificate per service and the router's access rules, for this
        # run only; deleted when it ends.
        deployment = write_deployment(log_dir / SECURE_DIR, endpoint, vehicle, specs)
        for name in specs:
            env_of[name]["PADLAND_ZENOH_CONFIG_FILE"] = str(deployment.config(name))
        out(f"secure: mutual TLS on {endpoint}, access control per service; certificates in "
            f"{deployment.directory} (deleted at the end of the run)")
    try:
        check_settings(specs, env_of)  # a bad setting ends here, before anything starts
    except PreflightError:
        if deployment is not None:
            shutil.rmtree(deployment.directory, ignore_errors=True)
        raise
    # Built after the check: BusSettings reads the environment (PADLAND_CONFIG ...) too.
    # A peer whatever the services are: it opens before its router, which a client cannot.
    observer_settings = BusSettings(vehicle=vehicle, zenoh_connect=[endpoint], zenoh_mode="peer")
    if deployment is not None:
        observer_settings = BusSettings(vehicle=vehicle,
                                        zenoh_config_file=deployment.config(OBSERVER))
    log_dir.mkdir(parents=True, exist_ok=True)
    shown = sim_scenario_name(opts)
    out(f"padland up: {', '.join(order)} (seed {opts.seed}, scenario {shown}, "
        f"{'lockstep' if opts.lockstep else 'real time'}, logs in {log_dir})")

    interrupted = threading.Event()
    caught: list[str] = []

    def on_signal(signum: int, _frame: object) -> None:
        caught.append(signal.Signals(signum).name)
        interrupted.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in STOP_SIGNALS}
    stop_with_launcher(interrupted)  # run by `padland chaos`: end with it, like the services
    outcome, failed = "", ""
    recorder = None
    session = zenoh.open(zenoh_config(observer_settings,
                                      wait_for_connect=False))  # opened before its router
    observer = Observer(session, vehicle)
    unhook = opts.session_hook(session, vehicle) if opts.session_hook else None
    rss_mb: dict[str, float | None] = {}
    launcher = Launcher(opts, env_of, log_dir, observer, out, wall0)
    codes: dict[str, int | None] = {}
    try:
        record_path = opts.recording()
        if record_path is not None:
            recorder = Recorder(session, vehicle, record_path, opts.image_format)
        for wave in start_waves(specs, order):
            # A wave's services depend only on earlier waves: start them together, then wait.
            started = [launcher.start(specs[name]) for name in wave]
            for r in started:
                why = observer.wait_alive(r.spec.name, READY_TIMEOUT_S, r.proc, interrupted)
                if why:
                    failed, outcome = r.spec.name, f"{r.spec.name} {why}"
                    break
                out(f"  {r.spec.name} ready ({time.monotonic() - wall0:.1f} s)")
            if outcome:
                break
        if px4 is not None and not outcome:
            try:
                start_px4(opts, px4, out)
            except ComposeError as exc:
                outcome, px4 = str(exc), None
        last_phase, next_progress = None, 0.0
        while not outcome:
            if observer.landed.wait(0.1):
                outcome = "landed"
                break
            if interrupted.is_set():
                break
            failed, outcome = launcher.supervise()
            if outcome:
                break
            tel = observer.telemetry
            if tel is not None and tel.phase is GatewayPhase.FAILED:
                outcome = MISSION_FAILED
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
        if interrupted.is_set():
            why = caught[0] if caught else "the end of its own launcher"
            failed, outcome = "", f"interrupted by {why}"
        wall_time_s = time.monotonic() - wall0
        out(_progress(observer, wall0))
    finally:
        rss_mb = {r.spec.name: peak_rss_mb(r.proc.pid) for r in launcher.running}
        codes = _stop_all(launcher.running)
        if px4 is not None:
            subprocess.run([str(opts.px4_launcher), "stop", str(px4)], capture_output=True,
                           timeout=60)
        recording_error = ""
        if recorder is not None:
            try:
                recorder.close()
            except RuntimeError as exc:  # the run's result stands; the recording is cut short
                recording_error = str(exc)
                out(f"note: {exc}")
        if unhook is not None:
            unhook()
        observer.close()
        session.close()
        if deployment is not None:
            shutil.rmtree(deployment.directory, ignore_errors=True)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    running = launcher.running
    if failed:
        r = next(r for r in running if r.spec.name == failed)
        out(f"FAILED: {outcome}; last lines of {r.log_path}:\n{_tail(r.log_path)}")
    for name, code in codes.items():
        if code not in (0, None) and name != failed:
            out(f"note: {name} {describe_exit(code)} at shutdown (log: {log_dir / name}.log)")
    services = {name: {"exit_code": codes.get(name), "rss_peak_mb": rss_mb.get(name),
                       **({k: getattr(observer.statuses[name], k) for k in
                           ("received", "published", "rejected", "dropped")}
                          | observer.statuses[name].detail if name in observer.statuses else {})}
                for name in order}
    gateway = observer.statuses.get("gateway")
    if outcome == MISSION_FAILED and gateway is not None and gateway.detail.get("phase_reason"):
        outcome = f"{MISSION_FAILED}: {gateway.detail['phase_reason']}"
    rejects = {f"{name} {counter.removeprefix('rejected:')}": int(n)
               for name, status in observer.statuses.items()
               for counter, n in status.detail.items() if counter.startswith("rejected:")}
    rejects.update({f"padland-up {counter.removeprefix('rejected:')}": n
                    for counter, n in observer.rejects.items()})
    summary: Summary = summarise(
        observer.truth, observer.sent, landed_phase=observer.landed.is_set(), seed=opts.seed,
        wall_time_s=wall_time_s, outcome=outcome, pad_radius_m=opts.pad_radius_m,
        pad=str(opts.pad) if opts.pad else None, lockstep=opts.lockstep,
        scenario=sim_scenario_name(opts),
        services=services,
        rejects=rejects)
    if summary.landed and not summary.landed_on_pad:
        summary.outcome = (f"landed {summary.position_error_m} m from the pad's centre, outside "
                           f"the {summary.pad_radius_m} m radius")
    data = summary.to_dict()
    data["restarts"] = [vars(r) for r in launcher.restarts]
    if recorder is not None:
        data["recording"] = {"path": str(recorder.path), "messages": sum(recorder.counts.values()),
                             "dropped": recorder.dropped,
                             "max_queued_mb": round(recorder.max_queued_bytes / 2**20, 1),
                             "error": recording_error}
        if opts.out_dir is not None and not recording_error:
            data["plots"] = _plot(recorder.path, opts.out_dir, out)
    out("summary: " + json.dumps({k: v for k, v in data.items() if k != "services"}))
    if rejects:
        out(f"rejected inputs ({sum(rejects.values())}): "
            + ", ".join(f"{k} {n}" for k, n in sorted(rejects.items())))
    summary_path = opts.summary_path or (opts.out_dir / "summary.json" if opts.out_dir else None)
    if summary_path is not None:
        summary_path.parent.mkdir(parents=True, exist_ok=True)
        summary_path.write_text(json.dumps(data, indent=2) + "\n")
        out(f"summary written to {summary_path}")
    if summary.landed_on_pad:
        return 0
    return EXIT_BAD_INPUT if failed and codes.get(failed) == EXIT_BAD_INPUT else 1


def _plot(recording: Path, out_dir: Path, out: Callable[[str], None]) -> list[str]:
    """The run's PNGs from its recording (see :mod:`services.recorder.plots`)."""
    from services.recorder.plots import plot_recording

    paths = plot_recording(recording, out_dir)
    out(f"plots: {', '.join(str(p) for p in paths)}")
    return [str(p) for p in paths]
