"""``padland eval vision``: every detector backend and the original baseline on rendered frames.

One run renders, with the sim's camera (:mod:`services.eval.scenes`), a grid of heights x a full
turn of yaw x offsets across the field of view x photometric conditions, a set of pad-free
frames and a few hover sequences at 3.5 m; every frame goes to every detector in turn, timed.

* Grid and pad-free frames are independent (each backend is ``reset()`` first, no prior): they
  give the detection rate per condition and height, the false-positive rate and the raw error.
* Hover sequences (20 Hz, small sway) go through the tracker core as in flight: each backend
  gets the truth as prior on the first frame (the hover starts acquired), then the prediction
  of its own track as the detector service makes it; its detections feed two trackers, the
  current one (:class:`PadTrack` with its defaults) and the original system's filter (Q = 1e-4 I
  per step, R centroid sigma 0.01 px, no gate), for the paper's table "plain vs with Kalman".

A detection counts as detected when it is valid and its centroid is within
``max(5 px, 0.1 sqrt(O_w O_h))`` of the truth; a valid detection farther away is "wrong". Raw
errors are over every valid detection (wrong ones included). The error statistics are those of
the paper's table: mean and standard deviation of the absolute error (plus bias, rms and a
robust standard deviation of the signed error, which is what the tracker's R is set from).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.assets import DEFAULT_PAD_PATH, load_pad
from services.detector.backends import Prior, prior_from_state
from services.detector.detector import Detection
from services.eval import scenes
from services.eval.detectors import BASELINE, BaselineDetector, backend_factories
from services.eval.stats import STATE_NAMES, error_stats, observation_error, percentiles_ms, rate
from services.sim.camera_model import Renderer
from services.tracker.track import LOST, TRACKING, PadTrack, TrackParams

PAD_SIZE_M = 1.0  # [m] the sim's default pad side
GRID_GROUND_SEED = 3
PAD_FREE_GROUND_SEED = 4
HOVER_GROUND_SEED = 5
HOVER_HEIGHT_M = 3.5  # [m] the paper's evaluation height
HOVER_RATE_HZ = 20.0  # [Hz] the sim's default camera rate
HOVER_WARMUP_S = 0.5  # [s] of each sequence not scored (the filters converge)
CORRECT_MIN_PX = 5.0  # [px]
CORRECT_FRAC = 0.1  # of the pad's size in the image

# The original system's filter (the values the tracker shipped with before it was tuned).
ORIGINAL_Q = np.diag([1e-4] * 10)  # per step, whatever the step's length
ORIGINAL_TRACK_PARAMS = TrackParams(
    R=np.diag([1e-4, 1e-4, 1e-2, 1e-2, 1e-2]),
    P0=np.diag([2.0, 2.0, 5.0, 5.0, 5.625] + [1e-3] * 5), gate_chi2=None)


class OriginalTrack(PadTrack):
    """The tracker as first shipped: :data:`ORIGINAL_TRACK_PARAMS`, Q = 1e-4 I every step."""

    def __init__(self) -> None:
        super().__init__(ORIGINAL_TRACK_PARAMS)

    def _process_noise(self, dt_s: float) -> np.ndarray:
        return ORIGINAL_Q


@dataclass(frozen=True)
class VisionOptions:
    """What ``padland eval vision`` was asked to do."""

    pad: Path = DEFAULT_PAD_PATH
    out_dir: Path | None = None
    quick: bool = False
    seed: int = 0
    progress: bool = True


@dataclass
class _Tally:
    """What one detector did over the run."""

    frames: int = 0
    detected: int = 0
    wrong: int = 0
    errors: list[np.ndarray] = field(default_factory=list)
    by_height: dict[float, list[int]] = field(default_factory=dict)  # h -> [frames, detected]
    errors_by_height: dict[float, list[np.ndarray]] = field(default_factory=dict)

    def add(self, det: Detection, truth: scenes.PadTruth, height_m: float) -> None:
        self.frames += 1
        counts = self.by_height.setdefault(height_m, [0, 0])
        counts[0] += 1
        if not det.valid:
            return
        e = observation_error(det.z(), truth.z())
        self.errors.append(e)
        self.errors_by_height.setdefault(height_m, []).append(e)
        tol_px = max(CORRECT_MIN_PX, CORRECT_FRAC * math.sqrt(truth.width_px * truth.height_px))
        if math.hypot(e[0], e[1]) <= tol_px:
            self.detected += 1
            counts[1] += 1
        else:
            self.wrong += 1

    def summary(self) -> dict[str, Any]:
        return {"frames": self.frames, "detection_rate": rate(self.detected, self.frames),
                "wrong_detection_rate": rate(self.wrong, self.frames),
                "detection_rate_by_height": {
                    f"{h:g}": rate(c[1], c[0]) for h, c in sorted(self.by_height.items())},
                "raw": error_stats(self.errors),
                "raw_rms_by_height": {
                    f"{h:g}": {k: v["rms"] for k, v in error_stats(e).items()}
                    for h, e in sorted(self.errors_by_height.items())}}


@dataclass
class _Result:
    """Everything measured for one detector."""

    name: str
    detector: Any
    grid: _Tally = field(default_factory=_Tally)
    by_condition: dict[str, _Tally] = field(default_factory=dict)
    pad_free_frames: int = 0
    false_positives: int = 0
    cold_s: list[float] = field(default_factory=list)
    tracking_s: list[float] = field(default_factory=list)
    hover_raw: list[np.ndarray] = field(default_factory=list)
    hover_kf: list[np.ndarray] = field(default_factory=list)
    hover_kf_original: list[np.ndarray] = field(default_factory=list)
    hover_frames: int = 0
    hover_gated: int = 0  # correct detections the current tracker's gate rejected
    hover_correct: int = 0
    error: str = ""

    def timed(self, frame: np.ndarray, prior: Any, sink: list[float]) -> Detection:
        t0 = time.perf_counter()
        det = self.detector.detect(frame, prior)
        sink.append(time.perf_counter() - t0)
        return det


def make_detectors(template: np.ndarray) -> tuple[list[_Result], dict[str, str]]:
    """Build every backend and the baseline; those that cannot use this pad are reported."""
    results, skipped = [], {}
    factories: dict[str, Callable[[], Any]] = dict(backend_factories(template))
    factories[BASELINE] = lambda: BaselineDetector(template)
    for name, make in factories.items():
        try:
            results.append(_Result(name, make()))
        except ValueError as exc:
            skipped[name] = str(exc)
    return results, skipped


def run_hover(results: list[_Result], renderer: Renderer, n_sequences: int, duration_s: float,
              seed: int, tick: Callable[[], Any], height_m: float = HOVER_HEIGHT_M) -> None:
    """Run hover sequences through every detector and both trackers, frame by frame."""
    rng = np.random.default_rng(seed)
    for k in range(n_sequences):
        poses = scenes.hover_sequence(seed * 1000 + k, height_m, duration_s, HOVER_RATE_HZ)
        pad_pos = np.array([*rng.uniform(-0.4, 0.4, size=2), 0.0])
        pad_yaw = float(rng.uniform(0.0, 2.0 * math.pi))
        tracks = {r.name: (PadTrack(), OriginalTrack()) for r in results}
        for r in results:
            r.detector.reset()
        for n, pose in enumerate(poses):
            frame = renderer.render(pose.vehicle_pos_ned, pose.vehicle_yaw_rad, pad_pos, pad_yaw)
            truth = scenes.truth_for(renderer, pose.vehicle_pos_ned, pose.vehicle_yaw_rad,
                                     pad_pos, pad_yaw)
            assert truth is not None
            scored = pose.stamp_s >= HOVER_WARMUP_S
            # The first frame's prior is the truth: the hover starts acquired (the grid measures
            # acquisition), so trackers-only backends (direct) are measured too.
            first_prior = Prior((float(truth.centroid_px[0]), float(truth.centroid_px[1])),
                                truth.width_px, truth.height_px, truth.theta_rad) if n == 0 \
                else None
            for r in results:
                track, original = tracks[r.name]
                prior = first_prior or _prior_from(track, pose.stamp_s)
                det = r.timed(frame, prior, r.tracking_s)
                z = det.z() if det.valid else None
                est = track.step(pose.stamp_s, z)
                est_original = original.step(pose.stamp_s, z)
                if not scored:
                    continue
                r.hover_frames += 1
                if z is not None:
                    e = observation_error(z, truth.z())
                    r.hover_raw.append(e)
                    correct = math.hypot(e[0], e[1]) <= max(
                        CORRECT_MIN_PX, CORRECT_FRAC * math.sqrt(truth.width_px * truth.height_px))
                    r.hover_correct += int(correct)
                    r.hover_gated += int(correct and not est.updated)
                if est.status != LOST:
                    r.hover_kf.append(observation_error(est.x[:5], truth.z()))
                if est_original.status != LOST:
                    r.hover_kf_original.append(observation_error(est_original.x[:5], truth.z()))
            tick()


def _prior_from(track: PadTrack, stamp_s: float) -> Prior | None:
    """The track's prediction for ``stamp_s`` as the detector service makes it (when tracking)."""
    est = track.estimate
    if est.status != TRACKING or track.last_stamp_s is None:
        return None
    return prior_from_state(est.x, stamp_s - track.last_stamp_s)


def _summary(r: _Result) -> dict[str, Any]:
    out = r.grid.summary()
    raw_hover = error_stats(r.hover_raw)
    out.update(
        false_positive_rate=rate(r.false_positives, r.pad_free_frames),
        pad_free_frames=r.pad_free_frames,
        raw=raw_hover, kalman=error_stats(r.hover_kf),
        kalman_original_filter=error_stats(r.hover_kf_original),
        raw_grid=out.pop("raw"),
        hover={"frames": r.hover_frames, "detection_rate": rate(r.hover_correct, r.hover_frames),
               "gate_acceptance_of_correct": rate(r.hover_correct - r.hover_gated,
                                                  r.hover_correct)},
        # What the tracker's R should be for this backend: robust std of the raw error.
        measured_r_std={name: raw_hover[name]["robust_std"] for name in STATE_NAMES},
        ms_per_frame=percentiles_ms(r.tracking_s),
        ms_per_frame_acquisition=percentiles_ms(r.cold_s),
        by_condition={c: t.summary() for c, t in r.by_condition.items()})
    return out


def _best(backends: dict[str, dict[str, Any]]) -> str | None:
    """Highest detection rate minus false-positive rate; ties: faster (p50 tracking ms)."""
    def key(item: tuple[str, dict[str, Any]]) -> tuple[float, float]:
        s = item[1]
        score = (s["detection_rate"] or 0.0) - (s["false_positive_rate"] or 0.0)
        return (round(score, 3), -(s["ms_per_frame"]["p50"] or math.inf))
    return max(backends.items(), key=key)[0] if backends else None


def evaluate(opts: VisionOptions, out: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the evaluation; returns the ``vision.json`` data (also written if ``out_dir``).

    Raises:
        FileNotFoundError, ValueError: if the pad image cannot be read.
    """
    from tqdm import tqdm

    template = load_pad(opts.pad)
    spec = scenes.QUICK_GRID if opts.quick else scenes.GridSpec()
    n_seq, seq_s = (1, 1.0) if opts.quick else (4, 3.0)
    grid_renderer = Renderer(template, PAD_SIZE_M, GRID_GROUND_SEED)
    pad_free_renderer = Renderer(template, PAD_SIZE_M, PAD_FREE_GROUND_SEED)
    hover_renderer = Renderer(template, PAD_SIZE_M, HOVER_GROUND_SEED)
    grid = scenes.grid_scenes(grid_renderer, spec, opts.seed)
    pad_free = scenes.pad_free_scenes(spec, opts.seed + 1)
    results, skipped = make_detectors(template)
    for name, why in skipped.items():
        out(f"eval vision: {name} skipped: {why}")
    total = len(grid) + len(pad_free) + n_seq * int(round(seq_s * HOVER_RATE_HZ))
    wall0 = time.monotonic()
    with tqdm(total=total, desc="eval vision", unit="frame", disable=not opts.progress,
              dynamic_ncols=True) as bar:
        for scene in grid:
            frame, truth = scenes.render_scene(grid_renderer, scene)
            assert truth is not None
            for r in results:
                r.detector.reset()
                det = r.timed(frame, None, r.cold_s)
                r.grid.add(det, truth, scene.height_m)
                r.by_condition.setdefault(scene.effect.name, _Tally()).add(
                    det, truth, scene.height_m)
            bar.update()
        for scene in pad_free:
            frame, _ = scenes.render_scene(pad_free_renderer, scene)
            for r in results:
                r.detector.reset()
                det = r.timed(frame, None, r.cold_s)
                r.pad_free_frames += 1
                r.false_positives += int(det.valid)
            bar.update()
        run_hover(results, hover_renderer, n_seq, seq_s, opts.seed + 2, bar.update)
    summaries = {r.name: _summary(r) for r in results}
    baseline = summaries.pop(BASELINE, None)
    data: dict[str, Any] = {
        "pad": str(opts.pad), "best": _best(summaries), "quick": opts.quick,
        "frames": {"grid": len(grid), "pad_free": len(pad_free),
                   "hover": n_seq * int(round(seq_s * HOVER_RATE_HZ))},
        "grid": {"heights_m": list(spec.heights_m), "yaws_deg": list(spec.yaws_deg),
                 "offsets": [list(o) for o in spec.offsets],
                 "conditions": [c.__dict__ for c in spec.conditions]},
        "wall_time_s": round(time.monotonic() - wall0, 1),
        "baseline": baseline, "backends": summaries, "skipped": skipped,
        "paper_kalman": {"centroid_x_px": 2.74, "centroid_y_px": 1.12, "angle_deg": 1.31,
                         "width_px": 7.0, "height_px": 9.36},
    }
    for line in markdown_table(data):
        out(line)
    if opts.out_dir is not None:
        opts.out_dir.mkdir(parents=True, exist_ok=True)
        (opts.out_dir / "vision.json").write_text(json.dumps(data, indent=2) + "\n")
        samples = {r.name: {"raw": r.hover_raw, "kalman": r.hover_kf} for r in results}
        for path in plot(data, samples, opts.out_dir):
            out(f"wrote {path}")
        out(f"wrote {opts.out_dir / 'vision.json'}")
    return data


def _fmt(v: float | None, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def markdown_table(data: dict[str, Any]) -> Iterable[str]:
    """The report as markdown lines: detection and speed, then the paper's error table."""
    rows = dict(data["backends"])
    if data["baseline"] is not None:
        rows["baseline (original)"] = data["baseline"]
    yield f"pad: {data['pad']}; best backend: {data['best']}"
    yield ""
    yield ("| detector | detection | wrong | false pos. | det. at 3.5 m hover | ms p50 / p95 "
           "(tracking) | ms p50 / p95 (acquisition) |")
    yield "|---|---|---|---|---|---|---|"
    for name, s in rows.items():
        yield (f"| {name} | {_pct(s['detection_rate'])} | {_pct(s['wrong_detection_rate'])} | "
               f"{_pct(s['false_positive_rate'])} | {_pct(s['hover']['detection_rate'])} | "
               f"{_fmt(s['ms_per_frame']['p50'], 1)} / {_fmt(s['ms_per_frame']['p95'], 1)} | "
               f"{_fmt(s['ms_per_frame_acquisition']['p50'], 1)} / "
               f"{_fmt(s['ms_per_frame_acquisition']['p95'], 1)} |")
    yield ""
    heights = sorted({h for s in rows.values() for h in s["detection_rate_by_height"]}, key=float)
    yield "| detection by height [m] | " + " | ".join(heights) + " |"
    yield "|---|" + "---|" * len(heights)
    for name, s in rows.items():
        by_h = s["detection_rate_by_height"]
        yield f"| {name} | " + " | ".join(_pct(by_h.get(h)) for h in heights) + " |"
    yield ""
    conditions = [c["name"] for c in data["grid"]["conditions"]]
    yield "| detection by condition | " + " | ".join(conditions) + " |"
    yield "|---|" + "---|" * len(conditions)
    for name, s in rows.items():
        by_c = s["by_condition"]
        yield f"| {name} | " + " | ".join(
            _pct(by_c[c]["detection_rate"]) if c in by_c else "-" for c in conditions) + " |"
    yield ""
    yield ("| 3.5 m hover, mean / std of abs. error | centroid x [px] | centroid y [px] | "
           "angle [deg] | width [px] | height [px] | gate accepts |")
    yield "|---|---|---|---|---|---|---|"
    order = ("centroid_x_px", "centroid_y_px", "angle_deg", "width_px", "height_px")
    paper = data["paper_kalman"]
    yield "| paper: SIFT + Kalman | " + " | ".join(
        f"{paper[k]:.2f}" for k in order) + " | - |"
    for name, s in rows.items():
        for label, key in (("raw", "raw"), ("Kalman", "kalman"),
                           ("original filter", "kalman_original_filter")):
            st = s[key]
            cells = " | ".join(f"{_fmt(st[k]['mean'])} / {_fmt(st[k]['std'])}" for k in order)
            gate = _pct(s["hover"]["gate_acceptance_of_correct"]) if key == "kalman" else "-"
            yield f"| {name} {label} | {cells} | {gate} |"
    yield ""
    yield "| measured R std (robust, 3.5 m hover) | x [px] | y [px] | w [px] | h [px] | θ [deg] |"
    yield "|---|---|---|---|---|---|"
    for name, s in rows.items():
        m = s["measured_r_std"]
        yield f"| {name} | " + " | ".join(_fmt(m[k], 3) for k in STATE_NAMES) + " |"


def plot(data: dict[str, Any], samples: dict[str, dict[str, list[np.ndarray]]],
         out_dir: Path) -> list[Path]:
    """Detection rate vs height, and the error distributions of the paper's Fig. 6.

    Args:
        data: the ``vision.json`` data.
        samples: per detector, ``{"raw": errors, "kalman": errors}`` of the hover sequences,
            each shape (N, 5) in Z order [px x4, deg].
        out_dir: where the PNGs go.

    Returns:
        The paths written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = dict(data["backends"])
    if data["baseline"] is not None:
        rows["baseline"] = data["baseline"]
    paths = []
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, s in rows.items():
        hs = sorted(s["detection_rate_by_height"], key=float)
        ax.plot([float(h) for h in hs], [100 * (s["detection_rate_by_height"][h] or 0.0)
                                         for h in hs], marker="o", label=name)
    ax.set_xlabel("height [m]")
    ax.set_ylabel("detection rate [%]")
    ax.set_ylim(0, 102)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"detection rate vs height ({Path(data['pad']).name})")
    fig.tight_layout()
    paths.append(out_dir / "detection_vs_height.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(1, 5, figsize=(17, 4.5))
    names = [n for n in rows if n in samples]
    for ax, i, state in zip(axes, (0, 1, 4, 2, 3), ("centroid_x_px", "centroid_y_px",
                                                     "angle_deg", "width_px", "height_px"),
                            strict=True):
        for offset, key, colour in ((-0.2, "raw", "tab:blue"), (0.2, "kalman", "tab:orange")):
            cols = [np.asarray(samples[n][key]).reshape(-1, 5)[:, i] for n in names]
            keep = [k for k, c in enumerate(cols) if c.size > 1]
            if not keep:
                continue
            parts = ax.violinplot([cols[k] for k in keep], positions=[k + offset for k in keep],
                                  widths=0.38, showmedians=True, showextrema=False)
            for body in parts["bodies"]:
                body.set_facecolor(colour)
                body.set_alpha(0.6)
        ax.set_xticks(np.arange(len(names)), names, rotation=45, ha="right")
        ax.set_title(f"error {state}")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.grid(alpha=0.3, axis="y")
    axes[0].plot([], [], color="tab:blue", lw=6, alpha=0.6, label="raw")
    axes[0].plot([], [], color="tab:orange", lw=6, alpha=0.6, label="Kalman")
    axes[0].legend()
    fig.suptitle("3.5 m hover: distribution of the error (observation - truth), median marked")
    fig.tight_layout()
    paths.append(out_dir / "errors_by_state.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    return paths
