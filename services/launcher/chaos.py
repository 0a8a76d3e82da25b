"""``padland chaos``: landings while services are killed and frozen at random moments.

Each trial is a complete ``padland up`` (a random seed, recorded with JPEG frames) into which
faults are injected after the visual approach began: SIGKILL, or SIGSTOP for a random time and
then SIGCONT (longer than ``--hung-after``: the launcher finds it hung, kills and restarts it).
Victims are the services whose compose ``restart:`` policy restarts them. The report: landings
completed on the pad, blind descents (must be 0), worst touchdown error, restarts and causes.

A blind descent (:func:`blind_descents`, pure) is a stretch of OFFBOARD flight that descends
(true vertical speed above ``DESCENT_MPS``) while the tracker's newest TRACKING state is older
than ``BLIND_AFTER_S``: the vehicle coming down without seeing the pad. Truth is the sim's.
"""

from __future__ import annotations

import json
import os
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from schemas import FlightMode, GroundTruth, TrackState, TrackStatus
from services.runtime.service import LAUNCHER_PID_ENV

DESCENT_MPS = 0.15  # [m/s] down: descending
BLIND_AFTER_S = 1.0  # [s] sim: gateway watchdog (0.5 s) + velocity lag, then it must hold
ON_PAD_M = 0.10  # [m] a touchdown this close to the pad centre is on the pad
# [s] wall after OFFBOARD within which faults are injected: inside the approach, which in
# lockstep on a quiet 2-core machine takes about 6 s of wall time (16 s of sim time)
FAULT_WINDOW_S = 4.0
TRIAL_TIMEOUT_S = 900.0  # [s] wall for one trial
NS_PER_S = 1e9


def blind_descents(truth: Sequence[GroundTruth], states: Sequence[TrackState],
                   blind_after_s: float = BLIND_AFTER_S, descent_mps: float = DESCENT_MPS
                   ) -> list[float]:
    """Sim times [s] at which a blind descent began (see the module docstring)."""
    tracking = sorted(s.header.stamp_ns for s in states if s.status is TrackStatus.TRACKING)
    starts: list[float] = []
    i, last_tracking, in_episode = 0, None, False
    for gt in truth:
        while i < len(tracking) and tracking[i] <= gt.header.stamp_ns:
            last_tracking, i = tracking[i], i + 1
        age_s = (float("inf") if last_tracking is None
                 else (gt.header.stamp_ns - last_tracking) / NS_PER_S)
        blind = (gt.flight_mode is FlightMode.OFFBOARD and not gt.on_ground
                 and gt.vehicle_velocity_ned_mps[2] > descent_mps and age_s > blind_after_s)
        if blind and not in_episode:
            starts.append(gt.header.stamp_ns / NS_PER_S)
        in_episode = blind
    return starts


@dataclass
class Fault:
    """One injected fault."""

    service: str
    kind: str  # "kill" or "freeze"
    after_offboard_s: float  # [s] wall
    freeze_s: float = 0.0


@dataclass
class Trial:
    """One chaos landing's result."""

    seed: int
    faults: list[Fault]
    landed: bool = False
    on_pad: bool = False
    position_error_m: float | None = None
    blind_descents: list[float] = field(default_factory=list)
    restarts: list[dict[str, object]] = field(default_factory=list)
    outcome: str = ""


def _children(pid: int) -> dict[int, str]:
    """Child pid -> command line, from /proc."""
    kids = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                kids[int(stat.parent.name)] = (stat.parent / "cmdline").read_bytes().replace(
                    b"\0", b" ").decode()
        except (OSError, IndexError, ValueError):  # ended meanwhile
            continue
    return kids


def _signal_service(up_pid: int, service: str, sig: int) -> bool:
    for pid, cmd in _children(up_pid).items():
        if cmd.rstrip().endswith(f"run {service}"):
            try:
                os.kill(pid, sig)
                return True
            except ProcessLookupError:
                return False
    return False


def plan_faults(rng: random.Random, victims: Sequence[str], hung_after_s: float) -> list[Fault]:
    """One or two faults at random moments of the approach."""
    faults = []
    for _ in range(rng.randint(1, 2)):
        kind = rng.choice(("kill", "freeze"))
        faults.append(Fault(rng.choice(list(victims)), kind,
                            round(rng.uniform(0.0, FAULT_WINDOW_S), 2),
                            round(rng.uniform(0.5, 2.0 * hung_after_s), 2)
                            if kind == "freeze" else 0.0))
    return sorted(faults, key=lambda f: f.after_offboard_s)


def run_trial(trial_dir: Path, seed: int, faults: list[Fault], hung_after_s: float,
              compose: Path, out: Callable[[str], None]) -> Trial:
    """One landing with its faults; reads the result from its summary and recording."""
    from services.recorder.plots import load_run

    trial_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "services.cli", "up", "--compose", str(compose), "--seed",
           str(seed), "--record", str(trial_dir / "run.mcap"), "--image-format", "jpeg",
           "--summary", str(trial_dir / "summary.json"), "--log-dir", str(trial_dir / "logs"),
           "--hung-after", str(hung_after_s)]
    up = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          env={**os.environ, LAUNCHER_PID_ENV: str(os.getpid())})
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert up.stdout is not None
        with (trial_dir / "up.log").open("w") as sink:
            for line in up.stdout:
                sink.write(line)
                sink.flush()
                lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    pending = list(faults)
    thaw: list[tuple[float, str]] = []
    offboard_at = None
    deadline = time.monotonic() + TRIAL_TIMEOUT_S
    try:
        while time.monotonic() < deadline:
            now = time.monotonic()
            dues = [offboard_at + f.after_offboard_s for f in pending[:1]] if offboard_at else []
            dues += [t for t, _ in thaw]
            try:
                line = lines.get(timeout=max(0.01, min(dues, default=now + 0.5) - now))
            except queue.Empty:
                line = ""
            if line is None:
                break
            if offboard_at is None and "phase=offboard" in line:
                offboard_at = time.monotonic()
            now = time.monotonic()
            while offboard_at is not None and pending and \
                    now >= offboard_at + pending[0].after_offboard_s:
                f = pending.pop(0)
                sig = signal.SIGKILL if f.kind == "kill" else signal.SIGSTOP
                if _signal_service(up.pid, f.service, sig):
                    out(f"    {f.kind} {f.service}" + (f" for {f.freeze_s:.1f} s"
                                                       if f.kind == "freeze" else ""))
                    if f.kind == "freeze":
                        thaw.append((now + f.freeze_s, f.service))
            for t, service in [x for x in thaw if x[0] <= now]:
                thaw.remove((t, service))
                _signal_service(up.pid, service, signal.SIGCONT)  # gone if it was found hung
        up.wait(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        if up.poll() is None:
            up.terminate()
            up.wait()
    result = Trial(seed, faults)
    summary_path = trial_dir / "summary.json"
    if not summary_path.is_file():
        result.outcome = f"no summary (launcher exit {up.returncode})"
        return result
    summary = json.loads(summary_path.read_text())
    result.landed, result.outcome = summary["landed"], summary["outcome"]
    result.position_error_m = summary["position_error_m"]
    result.on_pad = bool(result.landed and result.position_error_m is not None
                         and result.position_error_m < ON_PAD_M)  # 0.0 is on the pad
    result.restarts = summary.get("restarts", [])
    if (trial_dir / "run.mcap").is_file():
        run = load_run(trial_dir / "run.mcap")
        result.blind_descents = blind_descents(run.truth, run.states)
    return result


def chaos(trials: int, seed: int, out_dir: Path, compose: Path, hung_after_s: float = 3.0,
          out: Callable[[str], None] = print) -> dict[str, object]:
    """Run the trials; writes and returns the report (``out_dir/chaos.json``)."""
    from services.launcher.compose import active, load_compose

    specs = active(load_compose(compose, os.environ), set())
    victims = [n for n, s in specs.items() if s.restart.condition != "no"]
    rng = random.Random(seed)
    results = []
    for k in range(trials):
        landing_seed = rng.randint(1, 10_000)
        faults = plan_faults(rng, victims, hung_after_s)
        out(f"trial {k + 1}/{trials}: seed {landing_seed}, faults "
            + ", ".join(f"{f.kind} {f.service} at +{f.after_offboard_s:.1f} s" for f in faults))
        trial = run_trial(out_dir / f"trial-{k + 1:03d}", landing_seed, faults, hung_after_s,
                          compose, out)
        (out_dir / f"trial-{k + 1:03d}" / "run.mcap").unlink(missing_ok=True)  # large
        results.append(trial)
        out(f"  -> {'on the pad' if trial.on_pad else 'NOT on the pad'} "
            f"(error {trial.position_error_m} m), restarts {len(trial.restarts)}, "
            f"blind descents {len(trial.blind_descents)}: {trial.outcome}")
    errors = [t.position_error_m for t in results if t.landed and t.position_error_m is not None]
    report = {
        "trials": trials, "seed": seed,
        "landed_on_pad": sum(t.on_pad for t in results),
        "blind_descents": sum(len(t.blind_descents) for t in results),
        "worst_touchdown_error_m": max(errors) if errors else None,
        "restarts": sum(len(t.restarts) for t in results),
        "results": [asdict(t) for t in results],
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "chaos.json").write_text(json.dumps(report, indent=2) + "\n")
    out("chaos: " + json.dumps({k: v for k, v in report.items() if k != "results"}))
    return report
