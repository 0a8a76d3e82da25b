"""``padland up`` reports a service that dies (which one and why) instead of hanging."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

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
    assert proc.returncode == 1, proc.stdout
    assert "FAILED: detector exited with code 2 before it was ready" in proc.stdout
    assert "missing.png" in proc.stdout  # the end of the detector's log is shown
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["landed"] is False and "detector" in summary["outcome"]
    assert _processes_writing_to(tmp_path / "logs") == []  # nothing left running


def test_service_dying_mid_flight_is_reported_and_everything_stops(tmp_path: Path) -> None:
    up = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up", "--log-dir", str(tmp_path / "logs"),
         "--summary", str(tmp_path / "s.json")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        assert up.stdout is not None
        for line in up.stdout:  # blocks on the launcher's own progress output
            lines.append(line)
            if "phase=takeoff" in line:
                break
        victims = [pid for pid, cmd in _children(up.pid).items() if "run tracker" in cmd]
        assert len(victims) == 1, _children(up.pid)
        os.kill(victims[0], signal.SIGKILL)
        rest, _ = up.communicate(timeout=TIMEOUT_S)
    finally:
        if up.poll() is None:
            up.kill()
    out = "".join(lines) + rest
    assert up.returncode == 1, out
    assert f"FAILED: tracker exited with code {-signal.SIGKILL}" in out
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["landed"] is False
    assert summary["services"]["tracker"]["exit_code"] == -signal.SIGKILL
    # Every other service was stopped cleanly.
    for name in ("router", "detector", "controller", "gateway", "sim"):
        assert summary["services"][name]["exit_code"] == 0, (name, summary["services"][name])
    assert _processes_writing_to(tmp_path / "logs") == []
