"""The PNGs a drone engineer looks at first after a run, from its recording. Headless (Agg).

- ``trajectory.png``: the vehicle's path over the pad (top view, pad-relative, true pose) and
  its height above ground over time, with the flight mode.
- ``image_errors.png``: the pad's centroid and angle in the image: detector, tracker and the
  sim's projection of the pad's corners (ground truth), and the pixel error of each.
- ``commands.png``: the controller's setpoints (body velocities, yaw rate, mode).
- ``latency.png``: wall time per hop (frame → observation → state → setpoint → MAVLink send).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from schemas import (  # noqa: E402
    GroundTruth,
    Observation,
    Setpoint,
    SetpointSent,
    Telemetry,
    TrackState,
    keys,
)
from services.recorder.mcap_file import read  # noqa: E402

NS_PER_S = 1e9
NS_PER_MS = 1e6
DPI = 110


@dataclass
class Run:
    """The messages of one run that the plots use, each list in recording order."""

    truth: list[GroundTruth] = field(default_factory=list)
    observations: list[Observation] = field(default_factory=list)
    states: list[TrackState] = field(default_factory=list)
    setpoints: list[Setpoint] = field(default_factory=list)
    sent: list[SetpointSent] = field(default_factory=list)
    telemetry: list[Telemetry] = field(default_factory=list)


_STREAMS = {keys.GROUND_TRUTH: ("truth", GroundTruth), keys.OBSERVATION: ("observations",
            Observation), keys.TRACK_STATE: ("states", TrackState),
            keys.SETPOINT: ("setpoints", Setpoint), keys.SETPOINT_SENT: ("sent", SetpointSent),
            keys.TELEMETRY: ("telemetry", Telemetry)}


def load_run(path: Path) -> Run:
    """Read the plotted streams of a recording (any vehicle).

    Raises:
        services.recorder.mcap_file.RecordingError: if the file cannot be read.
    """
    run = Run()
    for rec in read(path):
        parts = rec.topic.split("/")
        stream = tuple(parts[2:4]) if len(parts) == 4 else None
        if stream in _STREAMS and rec.schema.startswith("padland."):
            name, cls = _STREAMS[stream]  # type: ignore[index]
            getattr(run, name).append(cls.model_validate(rec.message))
    return run


def _t(msgs: Sequence[object]) -> np.ndarray:
    return np.array([m.header.stamp_ns / NS_PER_S for m in msgs])  # type: ignore[attr-defined]


def trajectory_figure(run: Run) -> Figure:
    """Top view of the path relative to the pad, and height over time."""
    fig, (top, height) = plt.subplots(1, 2, figsize=(12, 5.5), dpi=DPI)
    if run.truth:
        pos = np.array([gt.vehicle_position_ned_m for gt in run.truth])
        pad = np.array(run.truth[-1].pad_position_ned_m)
        size, yaw = run.truth[-1].pad_size_m, run.truth[-1].pad_yaw_rad
        east, north = pos[:, 1] - pad[1], pos[:, 0] - pad[0]
        c, s = math.cos(yaw), math.sin(yaw)
        square = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1)]) * size / 2
        # Pad corners (north, east) rotated by the pad's yaw, drawn as (east, north).
        corners_n = c * square[:, 0] - s * square[:, 1]
        corners_e = s * square[:, 0] + c * square[:, 1]
        top.fill(corners_e, corners_n, color="0.85", label=f"pad ({size:.2f} m)")
        sc = top.scatter(east, north, c=_t(run.truth), s=6, cmap="viridis")
        fig.colorbar(sc, ax=top, label="sim time [s]")
        top.plot(east[-1], north[-1], "rx", ms=10, label="end")
        top.set_aspect("equal", adjustable="datalim")
        t = _t(run.truth)
        height.plot(t, [gt.height_agl_m for gt in run.truth], label="height AGL (truth)")
        if run.telemetry:
            height.plot(_t(run.telemetry), [m.height_agl_m for m in run.telemetry], "--",
                        lw=1, label="height AGL (autopilot)")
        modes = [gt.flight_mode.value for gt in run.truth]
        for i in range(1, len(modes)):
            if modes[i] != modes[i - 1]:
                height.axvline(t[i], color="0.6", lw=0.8)
                height.annotate(modes[i], (t[i], height.get_ylim()[1]), rotation=90,
                                va="top", fontsize=7, color="0.4")
    top.set(xlabel="east of pad [m]", ylabel="north of pad [m]", title="path over the pad (truth)")
    top.legend(loc="best", fontsize=8)
    height.set(xlabel="sim time [s]", ylabel="[m]", title="height above ground")
    height.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def image_errors_figure(run: Run) -> Figure:
    """Centroid x, y and angle in the image: detector, tracker, truth; and the pixel errors."""
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), dpi=DPI, sharex=True)
    truth = {gt.header.stamp_ns: gt for gt in run.truth
             if gt.pad_in_view and gt.pad_centroid_px is not None}
    valid = [o for o in run.observations if o.valid]
    # A lost track's numbers mean nothing: drawn as gaps.
    track = np.array([s.x[:5] if s.status.value != "lost" else [np.nan] * 5
                      for s in run.states]).reshape(-1, 5)
    for i, name in enumerate(("x", "y")):
        ax = axes[i]
        ax.plot(_t(list(truth.values())), [gt.pad_centroid_px[i] for gt in truth.values()],
                "k-", lw=1, label="truth")
        ax.plot(_t(valid), [o.centroid_px[i] for o in valid], ".", ms=3, label="detector")
        ax.plot(_t(run.states), track[:, i], "-", lw=1, label="tracker (not lost)")
        ax.set(ylabel=f"centroid {name} [px]")
        ax.legend(loc="best", fontsize=8)
    ax = axes[2]
    ax.plot(_t(list(truth.values())), [math.degrees(gt.pad_theta_rad or 0.0)
                                       for gt in truth.values()], "k-", lw=1, label="truth")
    ax.plot(_t(valid), [math.degrees(o.theta_rad) for o in valid], ".", ms=3, label="detector")
    ax.plot(_t(run.states), np.degrees(track[:, 4]), "-", lw=1, label="tracker (not lost)")
    ax.set(ylabel="theta [deg]")
    ax.legend(loc="best", fontsize=8)
    ax = axes[3]
    for label, msgs, xy in (("detector", valid, lambda o: o.centroid_px),
                            ("tracker", [s for s in run.states if s.status.value != "lost"],
                             lambda s: s.x[:2])):
        pairs = [(m.header.stamp_ns, xy(m)) for m in msgs if m.header.stamp_ns in truth]
        err = [math.dist(p, truth[stamp].pad_centroid_px) for stamp, p in pairs]
        median = np.median(err) if err else float("nan")
        ax.semilogy([stamp / NS_PER_S for stamp, _ in pairs], np.maximum(err, 1e-3), ".",
                    ms=3, label=f"{label} (median {median:.2f} px)")
    lost = [s for s in run.states if s.status.value == "lost"]
    if lost:
        ax.plot(_t(lost), np.full(len(lost), 1e-3), "r|", ms=8, label="track lost")
    ax.set(ylabel="centroid error [px]", xlabel="sim time [s]")
    ax.legend(loc="best", fontsize=8)
    axes[0].set_title("the pad in the image: detector and tracker vs ground truth")
    fig.tight_layout()
    return fig


def commands_figure(run: Run) -> Figure:
    """The controller's setpoints over time."""
    fig, (vel, yaw, mode) = plt.subplots(3, 1, figsize=(11, 8), dpi=DPI, sharex=True,
                                         height_ratios=[3, 2, 1])
    t = _t(run.setpoints)
    for name in ("vx_body_mps", "vy_body_mps", "vz_body_mps"):
        vel.plot(t, [getattr(sp, name) for sp in run.setpoints], lw=1, label=name)
    vel.set(ylabel="[m/s]", title="controller setpoints (body frame, z down)")
    vel.legend(loc="best", fontsize=8)
    yaw.plot(t, [sp.yaw_rate_radps for sp in run.setpoints], lw=1, label="yaw_rate_radps")
    yaw.set(ylabel="[rad/s]")
    modes = sorted({sp.mode.value for sp in run.setpoints})
    mode.plot(t, [modes.index(sp.mode.value) for sp in run.setpoints], drawstyle="steps-post")
    mode.set_yticks(range(len(modes)), modes)
    mode.set(xlabel="sim time [s]", ylabel="mode")
    fig.tight_layout()
    return fig


def hop_latencies_ms(run: Run) -> dict[str, np.ndarray]:
    """Wall time of each hop [ms], matched by the source frame's stamp.

    frame → observation: the observation's publish minus its frame's publish; then each next
    stage's publish minus the previous stage's; the last hop ends at the MAVLink send.
    """
    def by_stamp(msgs: Sequence[object]) -> dict[int, int]:
        return {m.header.stamp_ns: m.header.publish_wall_ns for m in msgs}  # type: ignore

    obs = {o.header.stamp_ns: o.header for o in run.observations if o.header.source_wall_ns}
    states, setpoints = by_stamp(run.states), by_stamp(run.setpoints)
    sent = {s.header.stamp_ns: s.send_wall_ns for s in run.sent}
    hops: dict[str, list[float]] = {"frame→observation": [], "observation→state": [],
                                    "state→setpoint": [], "setpoint→MAVLink": []}
    for stamp, h in obs.items():
        hops["frame→observation"].append((h.publish_wall_ns - h.source_wall_ns) / NS_PER_MS)
        if stamp in states:
            hops["observation→state"].append((states[stamp] - h.publish_wall_ns) / NS_PER_MS)
            if stamp in setpoints:
                hops["state→setpoint"].append((setpoints[stamp] - states[stamp]) / NS_PER_MS)
                if stamp in sent:
                    hops["setpoint→MAVLink"].append((sent[stamp] - setpoints[stamp])
                                                    / NS_PER_MS)
    return {k: np.array(v) for k, v in hops.items()}


def latency_figure(run: Run) -> Figure:
    """Per-hop latency distributions (box plot) with p50/p99 in the labels."""
    hops = hop_latencies_ms(run)
    fig, ax = plt.subplots(figsize=(10, 5), dpi=DPI)
    names = [k for k, v in hops.items() if v.size]
    data = [hops[k] for k in names]
    if data:
        ax.boxplot(data, whis=(1, 99), showfliers=True)
        ax.set_xticks(range(1, len(names) + 1),
                      [f"{k}\np50 {np.percentile(v, 50):.1f} / p99 {np.percentile(v, 99):.1f}"
                       for k, v in zip(names, data, strict=True)], fontsize=8)
    ax.set(ylabel="wall time [ms]", title="latency per hop (whiskers: p1-p99)")
    ax.set_yscale("log")
    fig.tight_layout()
    return fig


FIGURES = {"trajectory.png": trajectory_figure, "image_errors.png": image_errors_figure,
           "commands.png": commands_figure, "latency.png": latency_figure}


def plot_run(run: Run, out_dir: Path) -> list[Path]:
    """Write every figure of :data:`FIGURES` into ``out_dir``; returns the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, make in FIGURES.items():
        fig = make(run)
        fig.savefig(out_dir / name)
        plt.close(fig)
        paths.append(out_dir / name)
    return paths


def plot_recording(recording: Path, out_dir: Path) -> list[Path]:
    """Read a recording and write its PNGs (see :func:`plot_run`).

    Raises:
        services.recorder.mcap_file.RecordingError: if the file cannot be read.
    """
    return plot_run(load_run(recording), out_dir)
