"""``padland soak``: the pipeline for M minutes in real time, watching each service's RSS and CPU.

The looping landing: a recording's frames and telemetry are replayed again and again
(``padland replay --loop --telemetry``, stamps running on) at ``fps`` in real time into the
compose file's router, detector, tracker and controller, as processes. Every ``sample_s`` the
launcher reads each process's resident set and CPU time from /proc. The report (``soak.json``,
``soak.png``): RSS and CPU per service over time, RSS growth after the warm-up, dropped frames
and rejected payloads from the services' own counters.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import zenoh

from services.launcher.compose import ServiceSpec, active, load_compose
from services.launcher.up import Launcher, Observer, UpOptions, _free_port, _stop_all
from services.runtime import BusSettings, zenoh_config
from services.runtime.service import LAUNCHER_PID_ENV

PIPELINE = ("router", "detector", "tracker", "controller")
RECORDED_FPS = 20.0  # the sim's camera rate in a recording of `padland up`
WARMUP_FRACTION = 0.2  # the first fifth of the soak is warm-up (imports, caches, first frames)
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def proc_sample(pid: int) -> tuple[float, float] | None:
    """(RSS [MB], CPU time user+system [s]) of a process from /proc, None if it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    rss_kb = next((int(line.split()[1]) for line in status.splitlines()
                   if line.startswith("VmRSS:")), 0)
    # After the command name: field 14 (utime) and 15 (stime) are at 11 and 12.
    return rss_kb / 1024.0, (int(stat[11]) + int(stat[12])) / CLOCK_TICKS


def rss_growth(rss_mb: list[float], warmup_fraction: float = WARMUP_FRACTION) -> float | None:
    """Relative RSS growth from the end of the warm-up to the end (0.1 = +10 %). Pure."""
    start = int(len(rss_mb) * warmup_fraction)
    if len(rss_mb) - start < 2 or rss_mb[start] <= 0:
        return None
    return rss_mb[-1] / rss_mb[start] - 1.0


def plot_soak(report: dict, path: Path) -> None:
    """RSS and CPU per service over time, one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (rss, cpu) = plt.subplots(2, 1, figsize=(11, 7), sharex=True, dpi=110)
    t = report["t_s"]
    for name, series in report["services"].items():
        growth = series["rss_growth"]
        rss.plot(t, series["rss_mb"], label=f"{name} ({growth * 100:+.1f} % after warm-up)"
                 if growth is not None else name)
        cpu.plot(t, series["cpu_pct"], label=name)
    rss.axvline(t[int(len(t) * WARMUP_FRACTION)] if t else 0, color="0.6", ls="--", lw=0.8)
    rss.set(ylabel="RSS [MB]", title=f"soak: {report['minutes']:g} min at {report['fps']:g} FPS")
    cpu.set(ylabel="CPU [% of one core]", xlabel="wall time [s]")
    rss.legend(fontsize=8)
    cpu.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def soak(compose: Path, recording: Path, minutes: float, out_dir: Path, fps: float = 30.0,
         sample_s: float = 1.0, out: Callable[[str], None] = print) -> dict:
    """Run the soak; writes ``soak.json`` and ``soak.png`` into ``out_dir`` and returns the report.

    Raises:
        services.launcher.compose.ComposeError: if the compose file lacks a pipeline service.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
    variables = {**os.environ, "PADLAND_ZENOH_CONNECT": endpoint,
                 "PADLAND_ROUTER_LISTEN": endpoint}
    specs = active(load_compose(compose, variables), set())
    missing = [n for n in PIPELINE if n not in specs]
    if missing:
        from services.launcher.compose import ComposeError
        raise ComposeError(f"{compose}: no {', '.join(missing)} service")
    vehicle = specs["detector"].environment.get("PADLAND_VEHICLE", "uav1")
    replay_spec = ServiceSpec("replay", [
        "padland", "replay", str(recording.resolve()), "--loop", "--telemetry", "--speed",
        str(fps / RECORDED_FPS)], dict(specs["detector"].environment))
    env = {"PYTHONUNBUFFERED": "1", LAUNCHER_PID_ENV: str(os.getpid()),
           "PADLAND_STATUS_PERIOD_S": str(sample_s)}
    session = zenoh.open(zenoh_config(BusSettings(vehicle=vehicle, zenoh_connect=[endpoint]),
                                      wait_for_connect=False))  # opened before its router
    observer = Observer(session, vehicle)
    wall0 = time.monotonic()
    env_of = {spec.name: {**os.environ, **spec.environment, **env}
              for spec in (*specs.values(), replay_spec)}
    launcher = Launcher(replace(UpOptions(compose_file=compose), restart_budget=0), env_of,
                        out_dir / "logs", observer, out, wall0)
    (out_dir / "logs").mkdir(exist_ok=True)
    series: dict[str, dict[str, list[float]]] = {}
    t_s: list[float] = []
    never = threading.Event()
    try:
        for name in PIPELINE:
            r = launcher.start(specs[name])
            why = observer.wait_alive(name, 60.0, r.proc, never)
            if why:
                raise RuntimeError(f"{name} {why}")
        launcher.start(replay_spec)
        out(f"soak: {', '.join(PIPELINE)} + replay of {recording} at {fps:g} FPS for "
            f"{minutes:g} min")
        last_cpu: dict[str, float] = {}
        end = time.monotonic() + minutes * 60.0
        next_sample = time.monotonic()
        while time.monotonic() < end:
            dead = next((r for r in launcher.running if r.proc.poll() is not None), None)
            if dead is not None:
                raise RuntimeError(f"{dead.spec.name} exited with code {dead.proc.returncode}")
            now = time.monotonic()
            t_s.append(round(now - wall0, 2))
            for r in launcher.running:
                sample = proc_sample(r.proc.pid) or (0.0, last_cpu.get(r.spec.name, 0.0))
                s = series.setdefault(r.spec.name, {"rss_mb": [], "cpu_pct": []})
                cpu_s = sample[1]
                s["rss_mb"].append(round(sample[0], 2))
                s["cpu_pct"].append(round(100.0 * (cpu_s - last_cpu.get(r.spec.name, cpu_s))
                                          / sample_s, 1))
                last_cpu[r.spec.name] = cpu_s
            next_sample += sample_s
            never.wait(max(0.0, next_sample - time.monotonic()))  # pacing, not synchronisation
    finally:
        _stop_all(launcher.running)
        observer.close()
        session.close()
    report: dict = {"minutes": minutes, "fps": fps, "sample_s": sample_s, "t_s": t_s,
                    "services": {}}
    for name, s in series.items():
        st = observer.statuses.get(name)
        report["services"][name] = {
            **s, "rss_growth": rss_growth(s["rss_mb"]),
            "rss_mb_max": max(s["rss_mb"], default=None),
            "cpu_pct_mean": round(sum(s["cpu_pct"][1:]) / max(1, len(s["cpu_pct"]) - 1), 1),
            "received": st.received if st else None,
            "published": st.published if st else None, "dropped": st.dropped if st else None,
            "rejected": st.rejected if st else None}
    (out_dir / "soak.json").write_text(json.dumps(report, indent=1) + "\n")
    plot_soak(report, out_dir / "soak.png")
    out("soak: " + json.dumps({n: {k: v for k, v in s.items() if k not in ("rss_mb", "cpu_pct")}
                               for n, s in report["services"].items()}))
    return report
