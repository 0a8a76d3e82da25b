"""``padland eval landing``: Monte-Carlo landings in-process, through the services' own cores.

One trial is one lockstep landing, stepped exactly as the processes would step it, but in one
process with no bus and no sockets:

1. sim (``services/sim/__main__.py``): advance the world to the frame's time, send the
   autopilot's due MAVLink streams, render the frame and its ground truth;
2. gateway (``GatewayLoop.iterate`` of ``services/gateway/__main__.py``, the object the service
   runs): MAVLink in, telemetry out, mission commands, until the link is quiet;
3. detector -> tracker -> controller on that frame, each through its shell's own conversion
   functions (``observation``, ``track_state``, ``track_input``/``vehicle_input``,
   ``to_setpoint``);
4. gateway: ``GatewayLoop.forward`` the setpoint; the stand-in handles everything at the frame's
   time, as the lockstep sim does while it waits for the answer to that frame.

MAVLink between the gateway and the PX4 stand-in goes through pymavlink's encoder and parser
(the same bytes as over UDP, float32 rounding included). The gateway's link-side timing
(heartbeats, ACK retries, the stream rate) runs on sim time, as it would on a machine exactly as
fast as the sim. Trial ``i`` of a batch with ``--seed S`` is the world of seed ``S + i``: the
same world ``padland up --seed S+i`` flies.
"""

from __future__ import annotations

import math
import multiprocessing
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from schemas import Frame, Header, Observation, SetpointSent, Telemetry, TrackState
from services.assets import DEFAULT_PAD_PATH, load_pad
from services.controller.__main__ import to_setpoint, track_input, vehicle_input
from services.controller.landing import LandingController, LandingInputs
from services.controller.settings import ControllerSettings, camera_kwargs, pad_kwargs
from services.detector.__main__ import observation, prior_for, sides_for
from services.detector.__main__ import params_from as detector_params_from
from services.detector.backends import make_backend
from services.detector.lens import Lenses, detect_frame
from services.detector.settings import DetectorSettings
from services.eval.metrics import StepRecord, TrialOutcome, trial_outcome
from services.gateway.__main__ import GatewayLoop
from services.gateway.mission import TERMINAL
from services.gateway.settings import GatewaySettings
from services.runtime import Counters
from services.sim.__main__ import SimTime
from services.sim.__main__ import build_world as build_world_from_settings
from services.sim.settings import SimSettings
from services.sim.world import World
from services.tracker.__main__ import params_from as tracker_params_from
from services.tracker.__main__ import track_state
from services.tracker.settings import TrackerSettings
from services.tracker.track import PadTrack

NS_PER_S = 1e9
NAN = math.nan
NAN5 = (NAN,) * 5
KEEP_RECORDS_MAX_TRIALS = 4  # smaller batches keep every trial's records (else: fly it again)
MAX_LINK_ROUNDS = 20  # gateway <-> stand-in exchanges per frame before the link must be quiet


class ScenarioError(ValueError):
    """An unknown scenario or a bad override; the message says which and what is allowed."""


@dataclass(frozen=True)
class TrialSpec:
    """One in-process landing to fly.

    Attributes:
        scenario: scenario name (``services.sim.scenario.SCENARIOS``); ``overrides`` its
            dotted-key overrides, e.g. ``(("wind.mean_mps", 5.0),)``.
        controller: controller preset.
        seed: world seed (pad pose, start yaw, textures, noise).
        pad_path: pad image (sim texture and detector template); None: the bundled pad.
        detector: the detector's backend (``services.detector.backends``); ``method`` the
            feature backend's keypoint method.
        max_sim_time_s: a trial not ended by then counts as not landed.
        keep_records: return the step records (for plots) along with the outcome.
    """

    scenario: str = "ideal"
    overrides: tuple[tuple[str, Any], ...] = ()
    controller: str = "pid"
    seed: int = 1
    pad_path: str | None = None
    detector: str = "auto"
    method: str = "sift"
    max_sim_time_s: float = 120.0
    keep_records: bool = False


def sim_settings(spec: TrialSpec) -> SimSettings:
    """The sim service's settings for ``spec`` (scenario, overrides, seed).

    Raises:
        ScenarioError: unknown scenario or an override the scenario does not accept.
    """
    try:
        return SimSettings(seed=spec.seed, scenario=spec.scenario,
                           scenario_overrides=dict(spec.overrides))
    except ValueError as exc:  # pydantic's ValidationError is a ValueError
        raise ScenarioError(_first_error(exc)) from exc


def make_world(spec: TrialSpec, pad: np.ndarray) -> tuple[World, int]:
    """The world the sim service would build for ``spec``, and its frame period [ns].

    Raises:
        ScenarioError: unknown scenario or an override the scenario does not accept.
    """
    settings = sim_settings(spec)
    return build_world_from_settings(settings, pad), settings.period_ms * 1_000_000


def start_altitude_m(spec: TrialSpec) -> float:
    """The height the gateway takes off to: the scenario's start height (as ``padland up``)."""
    return sim_settings(spec).world_scenario().start.height_m


def _first_error(exc: ValueError) -> str:
    errors = getattr(exc, "errors", None)
    if errors is None:
        return str(exc)
    e = errors()[0]
    where = ".".join(str(p) for p in e["loc"])
    return f"{where}: {e['msg']}" if where else e["msg"]


class LocalPublisher:
    """A publisher in the shape of ``runtime.Publisher``: fills seq, hands the message on."""

    def __init__(self, sink: Callable[[Any], None]) -> None:
        self._sink = sink
        self._seq = 0

    def put(self, msg: Any) -> None:
        """Stamp ``header.seq`` and deliver."""
        msg.header.seq = self._seq
        self._seq += 1
        self._sink(msg)


@dataclass
class LocalBus:
    """What the gateway loop uses of a ``runtime.Bus``: clock, headers and counters."""

    clock: SimTime
    vehicle: str = "uav1"
    counters: Counters = field(default_factory=Counters)

    def header(self, stamp_ns: int, source_wall_ns: int = 0) -> Header:
        """A header for a new message (as ``Bus.header``)."""
        return Header(vehicle=self.vehicle, stamp_ns=stamp_ns, source_wall_ns=source_wall_ns)


class InProcessLink:
    """Both ends of a MAVLink 2 connection between the gateway and the PX4 stand-in, in memory.

    The gateway side looks like the pymavlink connection its shell uses (``mav`` writes here,
    ``recv_match`` reads); the sim side packs the stand-in's messages as the sim's link does
    (system 1, component 1). Every message crosses as bytes through pymavlink's parser.
    """

    def __init__(self, settings: GatewaySettings) -> None:
        self._to_px4 = bytearray()
        self._to_gateway: deque[Any] = deque()
        self.mav = mavlink.MAVLink(self, srcSystem=settings.source_system,
                                   srcComponent=settings.source_component)
        self._px4_parser = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._px4_parser.robust_parsing = True
        self._gateway_parser = mavlink.MAVLink(None, srcSystem=settings.source_system,
                                               srcComponent=settings.source_component)
        self._gateway_parser.robust_parsing = True
        self._sim_mav = mavlink.MAVLink(_Writer(self._deliver_to_gateway), srcSystem=1,
                                        srcComponent=1)

    # the gateway's side
    def write(self, data: bytes) -> None:
        """Bytes the gateway's ``mav`` sends towards the autopilot."""
        self._to_px4 += data

    def recv_match(self, blocking: bool = False) -> Any | None:
        """The next message from the autopilot, or None (never blocks)."""
        del blocking
        return self._to_gateway.popleft() if self._to_gateway else None

    # the sim's side
    def send_to_gateway(self, messages: Iterable[Any]) -> None:
        """The stand-in's messages, packed and parsed as over the wire."""
        for msg in messages:
            self._sim_mav.send(msg)

    def _deliver_to_gateway(self, data: bytes) -> None:
        self._to_gateway.extend(self._gateway_parser.parse_buffer(data) or [])

    def take_from_gateway(self) -> list[Any]:
        """The gateway's messages sent since the last call, parsed."""
        data, self._to_px4 = bytes(self._to_px4), bytearray()
        return [m for m in (self._px4_parser.parse_buffer(data) or [])
                if m.get_type() != "BAD_DATA"]

    @property
    def quiet(self) -> bool:
        """Nothing in flight either way."""
        return not self._to_px4 and not self._to_gateway


class _Writer:
    def __init__(self, sink: Callable[[bytes], None]) -> None:
        self.write = sink


@dataclass
class TrialResult:
    """A trial's outcome, and its step records if asked for."""

    outcome: TrialOutcome
    records: list[StepRecord] | None = None


def run_trial(spec: TrialSpec) -> TrialResult:
    """Fly one landing in-process; see the module docstring for the order of the steps.

    Raises:
        ScenarioError: unknown scenario or a bad override.
        OSError, ValueError: the pad image cannot be used.
    """
    wall0, cpu0 = time.perf_counter(), time.process_time()
    pad = load_pad(Path(spec.pad_path) if spec.pad_path else DEFAULT_PAD_PATH)
    world, period_ns = make_world(spec, pad)
    px4 = world.px4
    intrinsics = world.intrinsics

    sim_time = SimTime()
    bus = LocalBus(sim_time)
    scene = sim_settings(spec).world_scenario()
    # As padland up: the detector's and controller's pad side and camera are the scenario's.
    detector_settings = DetectorSettings(backend=spec.detector, method=spec.method,
                                         **pad_kwargs(scene.pad, "DETECTOR"))
    detector = make_backend(detector_settings.backend, pad, detector_params_from(detector_settings))
    lenses = Lenses()
    detector_name = (f"{detector.name}/{detector_settings.method}" if detector.name == "feature"
                     else detector.name)  # as the detector shell names it
    track = PadTrack(tracker_params_from(TrackerSettings()))
    controller = LandingController(ControllerSettings(
        preset=spec.controller, **camera_kwargs(scene.camera), **pad_kwargs(scene.pad, "CONTROLLER")
    ).landing_config())
    gateway_settings = GatewaySettings(start_altitude_m=start_altitude_m(spec))
    link = InProcessLink(gateway_settings)
    published: list[Telemetry] = []  # the gateway's telemetry since the controller last read
    sent: list[SetpointSent] = []
    gateway = GatewayLoop.build(gateway_settings, bus, link,
                                LocalPublisher(published.append),
                                LocalPublisher(sent.append), wall_s=lambda: sim_time.ns / NS_PER_S)

    def settle(t_s: float) -> None:
        """Gateway iterations and stand-in replies at ``t_s`` until the link is quiet."""
        for _ in range(MAX_LINK_ROUNDS):
            gateway.iterate(lambda: None)
            for msg in link.take_from_gateway():
                link.send_to_gateway(px4.handle(msg, t_s))
            if link.quiet:
                return

    records: list[StepRecord] = []
    prev_stamp_ns: int | None = None
    state_seen_by_detector: TrackState | None = None  # the detector's newest-only state inbox
    previous_telemetry: Telemetry | None = None
    outcome = f"not landed after {spec.max_sim_time_s:.0f} s of sim time"
    k = 0
    while k * period_ns <= spec.max_sim_time_s * NS_PER_S:
        t_ns = k * period_ns
        t_s = t_ns / NS_PER_S
        sim_time.ns = t_ns
        # sim
        world.advance_to(t_s)
        link.send_to_gateway(px4.due(t_s))
        shot = world.shoot(t_ns)
        truth = world.ground_truth(bus.header(shot.stamp_ns))
        # gateway: telemetry and mission for what the autopilot just said
        settle(t_s)
        # The controller reads every telemetry message (the detector the newest): each attitude
        # goes into its history.
        for msg in published:
            controller.add_attitude(msg.header.stamp_ns, msg.roll_rad, msg.pitch_rad)
        telemetry = published[-1] if published else previous_telemetry
        published.clear()
        previous_telemetry = telemetry
        # detector -> tracker -> controller (nothing for a dropped frame)
        obs: Observation | None = None
        cmd = state = None
        if shot.image is not None:
            frame = Frame.from_image(bus.header(shot.stamp_ns), shot.image, intrinsics)
            det = detect_frame(detector, lenses, frame.image(), frame.intrinsics, prior_for(
                state_seen_by_detector, frame, detector_settings.prior_max_age_s),
                sides_for(telemetry, frame, detector_settings))
            obs = observation(bus, frame, det, detector_name)
            est = track.step(obs.header.stamp_ns / NS_PER_S, obs.z() if obs.valid else None)
        if obs is not None and not est.ignored:
            state = track_state(bus.header(obs.header.stamp_ns, obs.header.source_wall_ns), obs,
                                est)
            state_seen_by_detector = state
            stamp_ns = state.header.stamp_ns
            dt_s = 0.0 if prev_stamp_ns is None else (stamp_ns - prev_stamp_ns) / NS_PER_S
            prev_stamp_ns = stamp_ns
            cmd = controller.update(dt_s, LandingInputs(sim_time.ns, track_input(state),
                                                        vehicle_input(telemetry)))
            gateway.forward(to_setpoint(bus.header(stamp_ns, state.header.source_wall_ns), cmd),
                            t_s)
        settle(t_s)
        records.append(StepRecord(
            t_s=t_s, truth=truth, obs_z=tuple(obs.z()) if obs is not None and obs.valid else NAN5,
            track_x=tuple(state.x[:5]) if state is not None else NAN5,
            track_status=state.status.value if state is not None else "",
            mode=cmd.mode.value if cmd is not None else "",
            vx=cmd.vx_body_mps if cmd else NAN, vy=cmd.vy_body_mps if cmd else NAN,
            vz=cmd.vz_body_mps if cmd else NAN, yaw_rate=cmd.yaw_rate_radps if cmd else NAN,
            controller_state=controller.phase.value,
            e_ctl=(_nan_if_none(cmd.e_x_px), _nan_if_none(cmd.e_y_px),
                   _nan_if_none(cmd.e_theta_rad)) if cmd else (NAN, NAN, NAN),
            phase=gateway.mission.phase.value, cx_px=intrinsics.cx_px, cy_px=intrinsics.cy_px))
        if gateway.mission.phase in TERMINAL:
            outcome = gateway.mission.phase.value
            break
        k += 1
    result = trial_outcome(spec.seed, records,
                           landed_phase=gateway.mission.phase.value == "landed",
                           retries=controller.retries, outcome=outcome,
                           wall_time_s=time.perf_counter() - wall0,
                           cpu_time_s=time.process_time() - cpu0)
    return TrialResult(result, records if spec.keep_records else None)


def _nan_if_none(value: float | None) -> float:
    return NAN if value is None else float(value)


# -- batches --------------------------------------------------------------------------------
@dataclass
class EvalOptions:
    """What ``padland eval landing`` was asked to do."""

    controllers: list[str]
    trials: int = 20
    seed: int = 1
    scenario: str = "default"
    overrides: tuple[tuple[str, Any], ...] = ()
    pad_path: str | None = None
    detector: str = "auto"
    method: str = "sift"
    jobs: int = 1
    out_dir: Path | None = None
    through_services: int = 0
    max_sim_time_s: float = 120.0
    progress: bool = True


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)  # one core per trial: the speed is per core, jobs add cores


def run_trials(specs: list[TrialSpec], jobs: int, progress: bool = True,
               desc: str = "trials") -> list[TrialResult]:
    """Fly ``specs`` (in ``jobs`` processes when > 1); results in the order of ``specs``."""
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    bar = tqdm(total=len(specs), desc=desc, unit="trial", disable=not progress, leave=False)
    try:
        if jobs <= 1:
            _worker_init()
            results = []
            for spec in specs:
                results.append(run_trial(spec))
                bar.update()
            return results
        # spawn, not fork: a forked child of a process whose OpenCV (or Zenoh) threads hold a
        # lock waits for it forever.
        with ProcessPoolExecutor(max_workers=jobs, initializer=_worker_init,
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(run_trial, spec) for spec in specs]
            for fut in futures:
                fut.add_done_callback(lambda _: bar.update())
            return [f.result() for f in futures]
    finally:
        bar.close()


def representative(outcomes: list[TrialOutcome]) -> int:
    """Index of the trial with the median touchdown error among the landed ones (else 0)."""
    landed = [(o.touchdown_error_m, i) for i, o in enumerate(outcomes)
              if o.touchdown_error_m is not None]
    if not landed:
        return 0
    landed.sort()
    return landed[(len(landed) - 1) // 2][1]


def evaluate(opts: EvalOptions, controller: str, out: Callable[[str], None] = print
             ) -> dict[str, object]:
    """One controller's batch: landing.json's content (and its files under ``opts.out_dir``)."""
    from services.eval.metrics import aggregate

    keep = opts.trials <= KEEP_RECORDS_MAX_TRIALS
    specs = [TrialSpec(opts.scenario, opts.overrides, controller, opts.seed + i, opts.pad_path,
                       opts.detector, opts.method, opts.max_sim_time_s, keep)
             for i in range(opts.trials)]
    wall0 = time.perf_counter()
    results = run_trials(specs, opts.jobs, opts.progress, desc=controller)
    batch_wall_s = time.perf_counter() - wall0
    outcomes = [r.outcome for r in results]
    rep = representative(outcomes)
    repeat_identical = None
    again = results[rep]
    if again.records is None:  # flown again with its records: same seed, same landing
        again = run_trial(TrialSpec(**{**specs[rep].__dict__, "keep_records": True}))
        repeat_identical = _same_landing(again.outcome, outcomes[rep])
    assert again.records is not None
    data = aggregate(outcomes, scenario=opts.scenario,
                     overrides=dict(opts.overrides), controller=controller, trials=opts.trials,
                     seed=opts.seed, detector=opts.detector, method=opts.method, jobs=opts.jobs,
                     batch_wall_time_s=batch_wall_s, representative_seed=specs[rep].seed,
                     representative_repeat_identical=repeat_identical)
    if opts.out_dir is not None:
        from services.eval.plots import plot_trial

        opts.out_dir.mkdir(parents=True, exist_ok=True)
        data["plots"] = [str(p.name) for p in plot_trial(again.records, opts.out_dir,
                                                         f"{controller}, seed {specs[rep].seed}")]
    if opts.through_services > 0:
        data["through_services"] = through_services(opts, controller, outcomes, out)
    if opts.out_dir is not None:
        import json

        path = opts.out_dir / "landing.json"
        path.write_text(json.dumps(data, indent=2) + "\n")
        out(f"written: {path}")
    return data


def _same_landing(a: TrialOutcome, b: TrialOutcome) -> bool:
    return all(getattr(a, k) == getattr(b, k) for k in (
        "landed", "touchdown_error_m", "heading_error_deg", "time_to_land_s", "frames"))



def services_env(opts: EvalOptions, controller: str) -> dict[str, str]:
    """The environment that makes ``padland up`` fly what an in-process trial flies."""
    import json

    spec = TrialSpec(opts.scenario, opts.overrides, controller)
    return {"PADLAND_CONTROLLER_PRESET": controller, "PADLAND_DETECTOR_BACKEND": opts.detector,
            "PADLAND_DETECTOR_METHOD": opts.method,
            "PADLAND_SIM_SCENARIO": opts.scenario,
            "PADLAND_SIM_SCENARIO_OVERRIDES": json.dumps(dict(opts.overrides)),
            "PADLAND_GATEWAY_START_ALTITUDE_M": repr(start_altitude_m(spec))}


def through_services(opts: EvalOptions, controller: str, outcomes: list[TrialOutcome],
                     out: Callable[[str], None] = print) -> list[dict[str, object]]:
    """The first ``opts.through_services`` seeds through the real processes, beside in-process.

    Each runs ``padland up`` (lockstep) with :func:`services_env`; its logs and summary go to
    ``<out>/services/seed<N>/`` when there is an output directory.
    """
    import json
    import tempfile

    from services.cli import default_compose_file
    from services.launcher.up import UpOptions, up

    rows = []
    with tempfile.TemporaryDirectory(prefix="padland-eval-") as tmp:
        for i in range(min(opts.through_services, len(outcomes))):
            seed = opts.seed + i
            log_dir = (opts.out_dir / "services" / f"seed{seed}" if opts.out_dir is not None
                       else Path(tmp) / f"seed{seed}")
            summary_path = log_dir / "summary.json"
            lines: list[str] = []
            up(UpOptions(compose_file=default_compose_file(), seed=seed,
                         pad=Path(opts.pad_path) if opts.pad_path else None,
                         summary_path=summary_path, log_dir=log_dir,
                         max_sim_time_s=opts.max_sim_time_s,
                         extra_env=services_env(opts, controller)), out=lines.append)
            summary = json.loads(summary_path.read_text())
            mine = outcomes[i]
            row: dict[str, object] = {
                "seed": seed, "services_landed": summary["landed"],
                "in_process_landed": mine.landed,
                "services_touchdown_error_m": summary["position_error_m"],
                "in_process_touchdown_error_m": mine.touchdown_error_m,
                "services_heading_error_deg": summary["heading_error_deg"],
                "in_process_heading_error_deg": mine.heading_error_deg,
                "services_time_to_land_s": summary["time_to_land_s"],
                "in_process_time_to_land_s": mine.time_to_land_s,
                "services_wall_time_s": summary["wall_time_s"],
                "in_process_wall_time_s": mine.wall_time_s}
            rows.append(row)
            out(f"  through the services, seed {seed}: touchdown "
                f"{_fmt(summary['position_error_m'], 4)} m (in-process "
                f"{_fmt(mine.touchdown_error_m, 4)} m), heading "
                f"{_fmt(summary['heading_error_deg'], 3)} deg ({_fmt(mine.heading_error_deg, 3)}),"
                f" time to land {_fmt(summary['time_to_land_s'], 2)} s "
                f"({_fmt(mine.time_to_land_s, 2)}), wall {summary['wall_time_s']:.1f} s "
                f"({mine.wall_time_s:.1f})")
    return rows


def _fmt(value: object, digits: int) -> str:
    return "-" if value is None else f"{float(value):.{digits}f}"  # type: ignore[arg-type]


def _pm(stats: dict[str, float | None], scale: float = 1.0, digits: int = 2) -> str:
    if stats.get("mean") is None:
        return "-"
    return f"{stats['mean'] * scale:.{digits}f} ± {stats['std'] * scale:.{digits}f}"  # type: ignore[operator]


def markdown_tables(batches: list[dict[str, Any]]) -> str:
    """The paper's two tables (and the rest of the batch figures) as markdown, one row each."""
    lines = ["Image errors during the landing (true pad in the image, all landing frames):", "",
             "| controller | RMSE x [px] | std x [px] | RMSE y [px] | std y [px] | RMSE θ [deg] "
             "| std θ [deg] |", "|---|---|---|---|---|---|---|"]
    for d in batches:
        r, s = d["image_error_rmse"], d["image_error_std"]
        lines.append(f"| {d['controller']} | " + " | ".join(
            f"{_fmt(r[k], 2)} | {_fmt(s[k], 2)}" for k in ("x_px", "y_px", "theta_deg")) + " |")
    lines += ["", "Touchdown (one sample per trial that touched down):", "",
              "| controller | success | x [cm] | y [cm] | error [cm] mean / p95 / max "
              "| θ [deg] | time to land [s] mean / p95 | retries mean / max "
              "| descents not tracking | speed [× real time] |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for d in batches:
        e, t, rt = d["touchdown_error_m"], d["time_to_land_s"], d["retries"]
        lines.append(
            f"| {d['controller']} | {100 * d['success_rate']:.0f} % of {d['trials']} | "
            f"{_pm(d['touchdown_error_x_m'], 100)} | {_pm(d['touchdown_error_y_m'], 100)} | "
            f"{_fmt(e['mean'] and e['mean'] * 100, 2)} / {_fmt(e['p95'] and e['p95'] * 100, 2)}"
            f" / {_fmt(e['max'] and e['max'] * 100, 2)} | {_pm(d['heading_error_deg'])} | "
            f"{_fmt(t['mean'], 1)} / {_fmt(t['p95'], 1)} | {_fmt(rt['mean'], 2)} / {rt['max']} | "
            f"{d['descents_while_not_tracking']} | {_fmt(d['speed_x_realtime'], 2)} |")
    return "\n".join(lines)


def main(opts: EvalOptions, out: Callable[[str], None] = print) -> int:
    """Run every controller's batch, print the tables; 0 if every trial succeeded, else 1."""
    batches = []
    for controller in opts.controllers:
        sub = opts.out_dir if opts.out_dir is None or len(opts.controllers) == 1 \
            else opts.out_dir / controller
        data = evaluate(EvalOptions(**{**opts.__dict__, "out_dir": sub}), controller, out)
        batches.append(data)
    out(f"\npadland eval landing: scenario {opts.scenario}"
        f"{' ' + str(dict(opts.overrides)) if opts.overrides else ''}, {opts.trials} trials from "
        f"seed {opts.seed}, detector {opts.detector} ({opts.method} features), in-process "
        f"lockstep\n")
    out(markdown_tables(batches))
    return 0 if all(d["success_rate"] == 1.0 for d in batches) else 1
