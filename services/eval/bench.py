"""``padland bench``: the numbers a deployment is chosen by, measured side by side in one run.

1. Detector ms per frame for every backend and the original baseline, interleaved frame by frame
   on the same rendered hover sequences (heights 1-8 m), each backend with its own tracker's
   prediction as prior, as in flight; the speed-up of each backend over the baseline.
2. The real pipeline in real time: ``padland up --realtime`` with the sim's camera at 30 FPS
   (the scenario override ``camera.rate_hz``); the sim's lockstep matches frames by whole ms, so
   the rate must have a whole-ms period and 1000/33 Hz = 30.3 FPS is the nearest to 30. Latency
   frame -> MAVLink send (the launcher's summary) and per hop, from the stamps every message
   carries (``source_wall_ns`` = frame publication, ``publish_wall_ns`` per hop):
   frame->observation, observation->state, state->setpoint, setpoint->MAVLink send.
3. The lockstep landing (the default ``padland up``): sim time / wall time while it runs.
4. Peak RSS (VmHWM) of every service process, from the launcher's summary.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from schemas import (
    DecodeError,
    GroundTruth,
    Message,
    Observation,
    Setpoint,
    SetpointSent,
    TrackState,
    decode,
    keys,
)
from services.assets import DEFAULT_PAD_PATH, load_pad
from services.eval import vision
from services.eval.detectors import BASELINE
from services.eval.stats import percentiles_ms
from services.launcher.up import UpOptions, up
from services.sim.camera_model import Renderer
from services.sim.scenario import scenario

REALTIME_RATE_HZ = 1000.0 / 33.0  # [Hz] 30.3 FPS: the whole-ms camera period nearest 30 FPS
HOPS = ("frame_to_observation", "observation_to_state", "state_to_setpoint",
        "setpoint_to_mavlink")


@dataclass(frozen=True)
class BenchOptions:
    """What ``padland bench`` was asked to do."""

    compose_file: Path
    pad: Path = DEFAULT_PAD_PATH
    out_dir: Path | None = None
    quick: bool = False
    progress: bool = True
    scenario: str | None = None  # the sim's world for the landings (None: the sim's setting)


class HopRecorder:
    """Collects per-hop wall times and sim-clock progress from the bus (a ``session_hook``)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.obs: dict[int, tuple[int, int]] = {}  # stamp -> (source_wall, publish_wall)
        self.state: dict[int, int] = {}  # stamp -> publish_wall
        self.setpoint: dict[int, int] = {}
        self.sent: dict[int, int] = {}  # stamp -> send_wall
        self.clock: list[tuple[float, int]] = []  # (monotonic wall [s], sim stamp [ns])

    def __call__(self, session: zenoh.Session, vehicle: str) -> Callable[[], None]:
        """Subscribe on the launcher's session; returns the function that unsubscribes."""
        subs = [
            self._sub(session, vehicle, keys.OBSERVATION, Observation, lambda m: self.obs.
                      __setitem__(m.header.stamp_ns, (m.header.source_wall_ns,
                                                      m.header.publish_wall_ns))),
            self._sub(session, vehicle, keys.TRACK_STATE, TrackState, lambda m: self.state.
                      __setitem__(m.header.stamp_ns, m.header.publish_wall_ns)),
            self._sub(session, vehicle, keys.SETPOINT, Setpoint, lambda m: self.setpoint.
                      __setitem__(m.header.stamp_ns, m.header.publish_wall_ns)),
            self._sub(session, vehicle, keys.SETPOINT_SENT, SetpointSent, lambda m: self.sent.
                      setdefault(m.header.stamp_ns, m.send_wall_ns)),
            self._sub(session, vehicle, keys.GROUND_TRUTH, GroundTruth, lambda m: self.clock.
                      append((time.monotonic(), m.header.stamp_ns))),
        ]

        def close() -> None:
            for sub in subs:
                sub.undeclare()
        return close

    def _sub(self, session: zenoh.Session, vehicle: str, stream: tuple[str, str],
             cls: type[Message], sink: Callable[[Any], None]) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = decode(str(sample.key_expr), sample.payload.to_bytes(), cls)
            except DecodeError:
                return
            with self._lock:
                sink(msg)
        return session.declare_subscriber(keys.stream_key(vehicle, stream), on_sample)

    def per_hop_ms(self) -> dict[str, dict[str, float | int | None]]:
        """p50 / p99 / count of each hop over the frames that went all the way [ms]."""
        with self._lock:
            hops: dict[str, list[float]] = {h: [] for h in HOPS}
            for stamp, send_ns in self.sent.items():
                if stamp not in self.obs or stamp not in self.state or stamp not in self.setpoint:
                    continue
                source_ns, obs_ns = self.obs[stamp]
                if source_ns <= 0:
                    continue
                values = (obs_ns - source_ns, self.state[stamp] - obs_ns,
                          self.setpoint[stamp] - self.state[stamp], send_ns - self.setpoint[stamp])
                for hop, v in zip(HOPS, values, strict=True):
                    hops[hop].append(v / 1e6)
        out: dict[str, dict[str, float | int | None]] = {}
        for hop, samples in hops.items():
            a = np.asarray(samples)
            out[hop] = {"p50": round(float(np.percentile(a, 50)), 3) if a.size else None,
                        "p99": round(float(np.percentile(a, 99)), 3) if a.size else None,
                        "count": int(a.size)}
        return out

    def frame_rate_hz(self) -> float | None:
        """Observations per sim second: the camera rate the pipeline really ran at."""
        with self._lock:
            stamps = sorted(self.obs)
        if len(stamps) < 2:
            return None
        return round((len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9), 2)

    def speed_x_realtime(self) -> float | None:
        """Sim time advanced per wall second between the first and last ground-truth sample."""
        with self._lock:
            if len(self.clock) < 2:
                return None
            (w0, s0), (w1, s1) = self.clock[0], self.clock[-1]
        return None if w1 <= w0 else round((s1 - s0) / 1e9 / (w1 - w0), 3)


def detector_timing(template: np.ndarray, quick: bool, progress: bool
                    ) -> dict[str, dict[str, float | None]]:
    """Milliseconds per frame (p50, p95) of every detector, interleaved on hover frames."""
    from tqdm import tqdm

    results, _ = vision.make_detectors(template)
    renderer = Renderer(template, vision.PAD_SIZE_M, vision.HOVER_GROUND_SEED)
    heights = (3.5,) if quick else (1.0, 2.0, 3.5, 5.0, 8.0)
    seq_s = 0.5 if quick else 2.0
    n = len(heights) * int(round(seq_s * vision.HOVER_RATE_HZ))
    with tqdm(total=n, desc="bench detectors", unit="frame", disable=not progress) as bar:
        for k, h in enumerate(heights):
            vision.run_hover(results, renderer, 1, seq_s, seed=100 + k, tick=bar.update,
                             height_m=h)
    return {r.name: percentiles_ms(r.tracking_s) for r in results}


def _run_up(opts: BenchOptions, lockstep: bool, out: Callable[[str], None]
            ) -> tuple[dict[str, Any], HopRecorder]:
    recorder = HopRecorder()
    extra = {} if lockstep else {"PADLAND_SIM_SCENARIO_OVERRIDES": json.dumps(
        {"camera.rate_hz": REALTIME_RATE_HZ})}
    summary_path = Path(opts.out_dir or ".") / f"up-{'lockstep' if lockstep else 'realtime'}.json"
    up(UpOptions(compose_file=opts.compose_file, pad=opts.pad, lockstep=lockstep,
                 scenario=opts.scenario,
                 summary_path=summary_path, max_sim_time_s=3.0 if opts.quick else 120.0,
                 timeout_s=120.0 if opts.quick else 600.0, extra_env=extra,
                 log_dir=None if opts.out_dir is None else opts.out_dir / (
                     "logs-lockstep" if lockstep else "logs-realtime"),
                 session_hook=recorder), out=lambda line: out("  " + line))
    return json.loads(summary_path.read_text()), recorder


def bench(opts: BenchOptions, out: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the benchmark; returns the ``bench.json`` data (also written if ``out_dir``).

    Raises:
        FileNotFoundError, ValueError: if the pad image cannot be read.
    """
    template = load_pad(opts.pad)
    if opts.scenario is not None:
        scenario(opts.scenario)  # an unknown name: ValueError before anything runs
    if opts.out_dir is not None:
        opts.out_dir.mkdir(parents=True, exist_ok=True)
    timing = detector_timing(template, opts.quick, opts.progress)
    base = timing.get(BASELINE, {}).get("p50")
    speedup = {name: (None if not base or not t["p50"] else round(base / t["p50"], 2))
               for name, t in timing.items() if name != BASELINE}
    out(f"real time at {REALTIME_RATE_HZ:.1f} FPS:")
    realtime, hops = _run_up(opts, lockstep=False, out=out)
    out("lockstep:")
    lockstep, clock = _run_up(opts, lockstep=True, out=out)
    rss = {}
    for name in realtime["services"]:
        values = [s["services"].get(name, {}).get("rss_peak_mb") for s in (realtime, lockstep)]
        values = [v for v in values if v is not None]
        rss[name] = max(values) if values else None
    per_hop = hops.per_hop_ms()
    data: dict[str, Any] = {
        "pad": str(opts.pad), "quick": opts.quick, "scenario": opts.scenario,
        "detector_ms_per_frame": timing, "speedup_vs_baseline": speedup,
        "camera_rate_hz": round(REALTIME_RATE_HZ, 3),
        "observed_frame_rate_hz": hops.frame_rate_hz(),
        "latency_ms": realtime["latency_ms"],
        "per_hop_ms": {hop: v["p50"] for hop, v in per_hop.items()},
        "per_hop_detail_ms": per_hop,
        "lockstep_speed_x_realtime": clock.speed_x_realtime(),
        "realtime_speed_x_realtime": hops.speed_x_realtime(),
        "rss_mb": rss,
        "realtime_run": {k: realtime[k] for k in ("landed", "outcome", "frames",
                                                  "position_error_m")},
        "lockstep_run": {k: lockstep[k] for k in ("landed", "outcome", "frames",
                                                  "position_error_m", "sim_time_s",
                                                  "wall_time_s")},
    }
    for line in markdown(data):
        out(line)
    if opts.out_dir is not None:
        (opts.out_dir / "bench.json").write_text(json.dumps(data, indent=2) + "\n")
        out(f"wrote {opts.out_dir / 'bench.json'}")
    return data


def markdown(data: dict[str, Any]) -> list[str]:
    """The benchmark as markdown lines."""
    lines = ["| detector | ms/frame p50 | p95 | speed-up vs baseline (p50) |", "|---|---|---|---|"]
    for name, t in data["detector_ms_per_frame"].items():
        ratio = data["speedup_vs_baseline"].get(name)
        lines.append(f"| {name} | {t['p50']} | {t['p95']} | "
                     f"{'1 (reference)' if name == BASELINE else f'{ratio}x'} |")
    lat = data["latency_ms"]
    lines += ["", f"frame -> MAVLink send at {data['camera_rate_hz']} FPS (observed "
                  f"{data['observed_frame_rate_hz']}), real time: "
                  f"p50 {lat.get('p50')} ms, p99 {lat.get('p99')} ms "
                  f"({lat.get('count')} setpoints)",
              "", "| hop | p50 [ms] | p99 [ms] |", "|---|---|---|"]
    for hop, v in data["per_hop_detail_ms"].items():
        lines.append(f"| {hop} | {v['p50']} | {v['p99']} |")
    lines += ["", f"lockstep sim speed: {data['lockstep_speed_x_realtime']} x real time", "",
              "| service | peak RSS [MB] |", "|---|---|"]
    lines += [f"| {name} | {mb} |" for name, mb in data["rss_mb"].items()]
    return lines
