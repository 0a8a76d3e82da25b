"""Plots of one landing like the paper's Figs. 7-9 (matplotlib, headless Agg backend).

* ``states.png`` (Fig. 7): the tracker's estimate X[0:5] (x_c, y_c, O_w, O_h, theta), the
  detector's observations and the true pad in the image;
* ``errors.png`` (Fig. 8): eq. 13's image errors, the controller's (on the estimate) and the
  true ones;
* ``height_velocity.png`` (Fig. 9): true height above ground and the commanded body velocities
  and yaw rate, with the controller's state along the top.

The grey band is the visual landing: OFFBOARD up to the land request. The true pad is drawn
while it is wholly in the image, the tracker's estimate while its track is not lost.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from services.eval.metrics import StepRecord, landing_window  # noqa: E402


def _column(records: Sequence[StepRecord], get) -> np.ndarray:  # noqa: ANN001 (a getter)
    return np.array([get(r) for r in records], dtype=float)


def _truth_centroid(r: StepRecord, i: int) -> float:
    c = r.truth.pad_centroid_px
    return math.nan if c is None or not r.truth.pad_in_view else c[i]


def _truth_theta_deg(r: StepRecord) -> float:
    th = r.truth.pad_theta_rad
    return math.nan if th is None or not r.truth.pad_in_view else math.degrees(th)


def _track(r: StepRecord, i: int) -> float:
    """The tracker's X[i], NaN while it has no track (lost: frozen, not to be acted on)."""
    return r.track_x[i] if r.track_status not in ("", "lost") else math.nan


def _band(axes: Sequence[plt.Axes], records: Sequence[StepRecord]) -> None:
    window = landing_window(records)
    if window:
        for ax in axes:
            ax.axvspan(window[0].t_s, window[-1].t_s, color="0.9", zorder=0)


def plot_trial(records: Sequence[StepRecord], out_dir: Path, title: str) -> list[Path]:
    """Write the three figures of one trial into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    t = _column(records, lambda r: r.t_s)
    paths = []

    fig, axes = plt.subplots(5, 1, sharex=True, figsize=(8, 10))
    names = ("x_c [px]", "y_c [px]", "O_w [px]", "O_h [px]", "θ [deg]")
    for i, (ax, name) in enumerate(zip(axes, names, strict=True)):
        scale = 180.0 / math.pi if i == 4 else 1.0
        ax.plot(t, _column(records, lambda r, i=i: r.obs_z[i]) * scale, ".", ms=2,
                color="tab:orange", label="detector Z")
        ax.plot(t, _column(records, lambda r, i=i: _track(r, i)) * scale, color="tab:blue",
                label="tracker X")
        if i < 2:
            ax.plot(t, _column(records, lambda r, i=i: _truth_centroid(r, i)), "--",
                    color="k", lw=0.8, label="true")
        if i == 4:
            ax.plot(t, _column(records, _truth_theta_deg), "--", color="k", lw=0.8,
                    label="true")
        ax.set_ylabel(name)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"pad in the image: {title}")
    axes[-1].set_xlabel("sim time [s]")
    _band(axes, records)
    paths.append(_save(fig, out_dir / "states.png"))

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    cx = _column(records, lambda r: r.cx_px)
    cy = _column(records, lambda r: r.cy_px)
    true_err = (cx - _column(records, lambda r: _truth_centroid(r, 0)),
                cy - _column(records, lambda r: _truth_centroid(r, 1)),
                -_column(records, _truth_theta_deg))
    ctl_err = (_column(records, lambda r: r.e_ctl[0]), _column(records, lambda r: r.e_ctl[1]),
               np.degrees(_column(records, lambda r: r.e_ctl[2])))
    for ax, name, ctl, true in zip(axes, ("e_x [px]", "e_y [px]", "e_θ [deg]"), ctl_err,
                                   true_err, strict=True):
        ax.plot(t, ctl, color="tab:blue", label="controller (estimate)")
        ax.plot(t, true, "--", color="k", lw=0.8, label="true")
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.set_ylabel(name)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"image errors (eq. 13): {title}")
    axes[-1].set_xlabel("sim time [s]")
    _band(axes, records)
    paths.append(_save(fig, out_dir / "errors.png"))

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    axes[0].plot(t, _column(records, lambda r: r.truth.height_agl_m), color="k")
    axes[0].set_ylabel("height [m]")
    for name, get in (("vx fwd", lambda r: r.vx), ("vy right", lambda r: r.vy),
                      ("vz down", lambda r: r.vz)):
        axes[1].plot(t, _column(records, get), label=name)
    axes[1].set_ylabel("command [m/s]")
    axes[1].legend(loc="upper right", fontsize=8)
    axes[2].plot(t, _column(records, lambda r: r.yaw_rate), color="tab:purple")
    axes[2].set_ylabel("yaw rate [rad/s]")
    axes[2].set_xlabel("sim time [s]")
    states = [r.controller_state for r in records]
    for i, s in enumerate(states):
        if i == 0 or s != states[i - 1]:
            axes[0].axvline(t[i], color="0.6", lw=0.5)
            axes[0].text(t[i], axes[0].get_ylim()[1], s, rotation=90, fontsize=6, va="top")
    axes[0].set_title(f"height and commands: {title}")
    _band(axes, records)
    paths.append(_save(fig, out_dir / "height_velocity.png"))
    return paths


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
