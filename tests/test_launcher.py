"""``padland up`` reports a service that dies (which one and why), and leaves no orphans."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

TIMEOUT_S = 180


def _children(pid: int) -> dict[int, str]:
    """Child pid -> command line, from /proc (no procps needed)."""
    kids = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            # Field 4 is the parent pid; the command name (field 2) may contain spaces.
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                cmdline = (stat.parent / "cmdline").read_bytes()
                kids[int(stat.parent.name)] = cmdline.replace(b"\0", b" ").decode()
        except (OSError, IndexError, ValueError):  # the process ended meanwhile
            continue
    return kids


def _processes_writing_to(log_dir: Path) -> list[int]:
    """Pids of processes that hold a file in ``log_dir`` open (the services' logs)."""
    pids = []
    for fd_dir in Path("/proc").glob("[0-9]*/fd"):
        try:
            if any(str(log_dir) in os.readlink(fd) for fd in fd_dir.iterdir()):
                pids.append(int(fd_dir.parent.name))
        except OSError:  # the process ended meanwhile, or is not ours to read
            continue
    return pids


def test_service_failing_at_start_is_named_with_its_log(tmp_path: Path) -> None:
    env = {**os.environ, "PADLAND_DETECTOR_TEMPLATE_PATH": str(tmp_path / "missing.png")}
    proc = subprocess.run(
        [sys.executable, "-m", "services.cli", "up", "--log-dir", str(tmp_path / "logs"),
         "--summary", str(tmp_path / "s.json")],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 2, proc.stdout  # the service refused its input: bad input
    assert "FAILED: detector exited with code 2 before it was ready" in proc.stdout
    assert "missing.png" in proc.stdout  # the end of the detector's log is shown
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["landed"] is False and "detector" in summary["outcome"]
    assert _processes_writing_to(tmp_path / "logs") == []  # nothing left running


def test_service_dying_mid_flight_is_reported_and_everything_stops(tmp_path: Path) -> None:
    # The tracker's compose policy restarts it; with no restart budget its death ends the run.
    up = _start_up(tmp_path, "--restart-budget", "0")
    out = _kill_at(up, "phase=takeoff", "tracker")
    assert up.returncode == 1, out
    assert "FAILED: tracker killed by SIGKILL (restart budget of 0 used)" in out
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["landed"] is False
    assert summary["services"]["tracker"]["exit_code"] == -signal.SIGKILL
    # Every other service was stopped cleanly.
    for name in ("router", "detector", "controller", "gateway", "sim"):
        assert summary["services"][name]["exit_code"] == 0, (name, summary["services"][name])
    assert _processes_writing_to(tmp_path / "logs") == []


@pytest.mark.parametrize("args", [(), ("--realtime",)], ids=["lockstep", "realtime"])
def test_a_gateway_killed_in_the_approach_is_restarted_and_the_landing_completes(
        tmp_path: Path, args: tuple[str, ...], monkeypatch: pytest.MonkeyPatch) -> None:
    """SIGKILL of the gateway in OFFBOARD: padland up restarts it (compose on-failure), the new
    gateway finds the vehicle armed in the air and takes it back; the vehicle lands on the pad.

    In lockstep the sim waits, so PX4 is still in OFFBOARD. In real time the outage (a restart
    takes about 1 s) outlasts a COM_OF_LOSS_T of 0.3 s: PX4's failsafe takes the vehicle (RTL:
    it climbs) and, as PX4 does, gives it back to OFFBOARD when the new gateway's setpoints
    come; if it has not yet, the new gateway asks for OFFBOARD itself."""
    if args:
        monkeypatch.setenv("PADLAND_SIM_COM_OF_LOSS_T_S", "0.3")
        # RTL climbs to its return height first: 30 m by default, and at 3 m/s the climb
        # before the new gateway's setpoints (about 3 s) then cost a 9 m descent (58 s a run).
        monkeypatch.setenv("PADLAND_SIM_RTL_RETURN_ALT_M", "4")
    up = _start_up(tmp_path, *args)
    out = _kill_at(up, "phase=offboard", "gateway")
    assert up.returncode == 0, out
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["landed_on_pad"] is True, summary["outcome"]
    assert [(r["service"], r["cause"]) for r in summary["restarts"]] == [
        ("gateway", "killed by SIGKILL")]
    log = (tmp_path / "logs" / "gateway.log").read_text()
    assert "resum" in log, log[-2000:]  # the new gateway took the flying vehicle back
    sim = summary["services"]["sim"]
    assert sim["offboard_failsafes"] == (1 if args else 0), sim
    assert _processes_writing_to(tmp_path / "logs") == []


def _kill_at(up: subprocess.Popen[str], marker: str, service: str) -> str:
    """SIGKILL ``service`` once the launcher prints ``marker``; the launcher's whole output."""
    try:
        lines = _read_until(up, marker)
        victims = [pid for pid, cmd in _children(up.pid).items() if f"run {service}" in cmd]
        assert len(victims) == 1, _children(up.pid)
        os.kill(victims[0], signal.SIGKILL)
        rest, _ = up.communicate(timeout=TIMEOUT_S)
    finally:
        if up.poll() is None:
            up.kill()
    return "".join(lines) + rest


def _wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    """Wait (pidfd, no polling) until each process has ended; returns those still running."""
    left = []
    for pid in pids:
        try:
            fd = os.pidfd_open(pid)
        except ProcessLookupError:
            continue
        try:
            ready, _, _ = select.select([fd], [], [], timeout_s)
            if not ready:
                left.append(pid)
        finally:
            os.close(fd)
    return left


def _start_up(tmp_path: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up", "--log-dir", str(tmp_path / "logs"),
         "--summary", str(tmp_path / "s.json"), *args],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _read_until(up: subprocess.Popen[str], marker: str) -> list[str]:
    lines = []
    assert up.stdout is not None
    for line in up.stdout:  # blocks on the launcher's own progress output
        lines.append(line)
        if marker in line:
            return lines
    raise AssertionError(f"launcher ended before {marker!r}:\n{''.join(lines)}")


@pytest.mark.parametrize(("sig", "marker"), [
    (signal.SIGHUP, "router ready"),  # during start-up: a closed terminal
    (signal.SIGTERM, "phase=takeoff"),  # in flight: timeout, docker stop, systemd
    (signal.SIGINT, "phase=offboard"),  # Ctrl-C during the approach
    (signal.SIGKILL, "phase=takeoff"),  # the launcher itself dies: the kernel stops services
])
def test_no_service_outlives_the_launcher(tmp_path: Path, sig: signal.Signals,
                                          marker: str) -> None:
    up = _start_up(tmp_path)
    try:
        lines = _read_until(up, marker)
        services = _children(up.pid)
        assert services, "no service processes found"
        up.send_signal(sig)
        rest, _ = up.communicate(timeout=TIMEOUT_S)
    finally:
        if up.poll() is None:
            up.kill()
    out = "".join(lines) + rest
    if sig == signal.SIGKILL:
        assert up.returncode == -signal.SIGKILL
    else:
        assert up.returncode == 1, out
        summary = json.loads((tmp_path / "s.json").read_text())
        assert summary["outcome"] == f"interrupted by {sig.name}", summary["outcome"]
        assert summary["landed"] is False
    # Every service the launcher had started is gone (PR_SET_PDEATHSIG after SIGKILL).
    assert _wait_gone(list(services), TIMEOUT_S) == [], services
    assert _processes_writing_to(tmp_path / "logs") == []


@pytest.mark.timeout(1500)  # one complete landing; minutes on a loaded 2-core machine
def test_chaos_landing_survives_the_routers_death_and_a_hung_gateway(tmp_path: Path) -> None:
    """``padland chaos --trials 1``: seed 2122 freezes the gateway past the hang limit, then
    kills the router, in the first 1.5 s of the approach (fault times are wall time after
    OFFBOARD, and a lockstep landing can end 6 s after it). The launcher restarts both, the
    summary lists each restart with its cause, the vehicle never descends blind and lands on
    the pad."""
    proc = subprocess.run(
        [sys.executable, "-m", "services.cli", "chaos", "--trials", "1", "--seed", "2122",
         "--out", str(tmp_path), "--hung-after", "3"],
        cwd=REPO, capture_output=True, text=True, timeout=1400)
    report = json.loads((tmp_path / "chaos.json").read_text())
    (trial,) = report["results"]
    assert [(f["kind"], f["service"]) for f in trial["faults"]] == [
        ("freeze", "gateway"), ("kill", "router")]
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert report["landed_on_pad"] == 1 and report["blind_descents"] == 0
    assert report["worst_touchdown_error_m"] < 0.10
    causes = {r["service"]: r["cause"] for r in trial["restarts"]}
    assert causes["router"] == "killed by SIGKILL"
    # Frozen 5.9 s against a 3 s limit: found hung (no status), killed and restarted.
    assert causes["gateway"].startswith("hung (no status for "), causes
    summary = json.loads((tmp_path / "trial-001" / "summary.json").read_text())
    assert summary["restarts"] == trial["restarts"]
    assert all(s["exit_code"] == 0 for s in summary["services"].values()), summary["services"]


def test_restart_policies_come_from_compose() -> None:
    from services.launcher.compose import ComposeError, RestartPolicy, load_compose, parse_compose

    declared = {n: s.restart for n, s in load_compose(REPO / "docker-compose.yml", {}).items()}
    assert {n for n, p in declared.items() if p.condition == "on-failure"} == {
        "router", "detector", "tracker", "controller", "gateway"}
    assert declared["sim"] == RestartPolicy("no")
    text = ("services:\n  a: {command: [x], restart: 'on-failure:2'}\n"
            "  b: {command: [x], restart: always}\n  c: {command: [x]}\n")
    specs = parse_compose(text, {})
    assert specs["a"].restart == RestartPolicy("on-failure", 2)
    assert specs["a"].restart.restarts_after(-9) and not specs["a"].restart.restarts_after(0)
    assert specs["a"].restart.restarts_after(None)  # killed as hung
    assert specs["b"].restart.restarts_after(0) and not specs["c"].restart.restarts_after(1)
    with pytest.raises(ComposeError, match=r"restart 'sometimes'"):
        parse_compose("services:\n  a: {command: [x], restart: sometimes}\n", {})


def test_a_service_whose_shutdown_hangs_is_ended_by_the_kernel_after_its_grace() -> None:
    """Once told to stop, a service has ``grace_s`` to exit, then SIGALRM (default action) ends
    it: a hung shutdown (once, a router's Zenoh close after its launcher's SIGKILL, in CI) no
    longer leaves an orphan when no launcher is left to send SIGKILL."""
    hung = ("import sys, time\n"
            "from services.runtime import stop_on_signals\n"
            "stop = stop_on_signals(grace_s=1)\n"
            "print('ready', flush=True)\n"
            "stop.wait()\n"
            "print('stopping', flush=True)\n"
            "time.sleep(3600)  # a shutdown that never returns\n")
    proc = subprocess.Popen([sys.executable, "-c", hung], cwd=REPO, stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "ready\n"
        proc.send_signal(signal.SIGTERM)
        assert proc.stdout.readline() == "stopping\n"  # the stop event was set, then it hung
        proc.wait(timeout=30)  # 1 s of grace; the margin is for a loaded machine
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGALRM


def test_a_signal_delivered_to_another_thread_stops_the_service() -> None:
    """The kernel delivers a process's SIGTERM to any thread (often one of Zenoh's). A Python
    handler would run only once the main thread, blocked in ``stop.wait()``, woke up: a router
    whose launcher was SIGKILLed stayed up that way (in CI, and here under load)."""
    other_thread = ("import signal, sys, threading, time\n"
                    "from services.runtime import stop_on_signals\n"
                    "stop = stop_on_signals()\n"
                    "def other():\n"
                    "    signal.pthread_kill(threading.get_ident(), signal.SIGTERM)\n"
                    "    time.sleep(3600)\n"
                    "threading.Thread(target=other, daemon=True).start()\n"
                    "stop.wait()\n"
                    "print('stopped', flush=True)\n")
    proc = subprocess.run([sys.executable, "-c", other_thread], cwd=REPO, capture_output=True,
                          text=True, timeout=60)  # without the fix: blocked until the timeout
    assert proc.returncode == 0 and proc.stdout == "stopped\n", proc.stdout + proc.stderr
