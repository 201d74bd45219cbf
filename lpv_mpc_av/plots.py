"""Thesis-style figures (chapter 5) with matplotlib's headless Agg backend.

Each function takes one or more runs as dicts of arrays (t, states (K+1, 6), inputs (K, 2),
optional ref (K+1, 6), label, optional aborted) so offline runs and bag runs are drawn the same way.

A run that leaves the reference's extent plus a margin (:func:`path_box`: a diverged run, or one
the plant stopped) is never drawn on axes scaled to it: the axes stay on the reference (the path
and state figures) or on the runs that stayed near it (the error figures), and its legend entry
says that it diverged and leaves the plot. The cross-track figure has a log axis, so the LPV-MPC's
centimetres and a diverging linear MPC's metres are both readable.
"""
from __future__ import annotations

import math
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from lpv_mpc_av.metrics import cross_track, wrap  # noqa: E402

CROSS_TRACK_FLOOR_M = 1e-4  # the log axis's floor: errors below 0.1 mm are drawn at it
# margins around the reference's range per state (Vx, Vy, psi, psidot, X, Y) before a run counts as off the plot
STATE_MARGIN = (5.0, 2.0, 1.0, 1.0, 10.0, 10.0)


def _save(fig, path):
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def path_box(ref_xy) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax): the reference's extent plus max(10 m, 15 % of its larger side)."""
    ref_xy = np.asarray(ref_xy, dtype=float)
    lo, hi = ref_xy.min(axis=0), ref_xy.max(axis=0)
    m = max(10.0, 0.15 * float(np.max(hi - lo)))
    return lo[0] - m, hi[0] + m, lo[1] - m, hi[1] + m


def off_plot(run, box) -> bool:
    """True when the run's path leaves ``box`` (or is not finite): it diverged."""
    xy = run["states"][:, 4:6]
    return bool(not np.all(np.isfinite(xy)) or xy[:, 0].min() < box[0] or xy[:, 0].max() > box[1]
                or xy[:, 1].min() < box[2] or xy[:, 1].max() > box[3])


def _label(run, off: bool) -> str:
    if off:
        return run["label"] + " (diverged: leaves the plot)"
    return run["label"] + (" (run failed)" if run.get("aborted") else "")


def _offs(runs, ref_xy):
    if ref_xy is None:
        return [False] * len(runs)
    box = path_box(ref_xy)
    return [off_plot(r, box) for r in runs]


def _note(ax, text):
    ax.text(0.01, 0.99, text, transform=ax.transAxes, va="top", fontsize=8, color="tab:red",
            bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"})


def path_figure(runs, ref_xy, path, title="Trajectory tracking"):
    """Path of every run against the reference (thesis Figures 5.1 / 5.8 / 5.15)."""
    fig, ax = plt.subplots(figsize=(7, 5.5))
    ax.plot(ref_xy[:, 0], ref_xy[:, 1], "k--", lw=1.5, label="reference")
    offs = _offs(runs, ref_xy)
    for r, off in zip(runs, offs):
        ax.plot(r["states"][:, 4], r["states"][:, 5], lw=1.2, label=_label(r, off))
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_title(title)
    if any(offs):
        box = path_box(ref_xy)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlim(box[0], box[1])
        ax.set_ylim(box[2], box[3])
        _note(ax, "axes clipped to the reference's extent: a run diverged")
    else:
        ax.axis("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def inputs_figure(runs, path, limits=None):
    """Steering angle and acceleration command (Figures 5.2 / 5.3), with the hard limits of
    ``limits`` (a Constraints: delta_max, accel_min, accel_max) as dashed lines."""
    fig, axs = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for r in runs:
        t = r["t"][: len(r["inputs"])]
        axs[0].plot(t, np.degrees(r["inputs"][:, 0]), label=r["label"])
        axs[1].plot(t, r["inputs"][:, 1], label=r["label"])
    if limits is not None:
        d = math.degrees(limits.delta_max)
        for k, (lo, hi, what) in enumerate(((-d, d, "deg"), (limits.accel_min, limits.accel_max, "m/s^2 (of the net Vx')"))):
            for v in (lo, hi):
                axs[k].axhline(v, color="tab:red", ls="--", lw=1)
            axs[k].plot([], [], color="tab:red", ls="--", lw=1, label=f"limits {lo:.3g} / {hi:.3g} {what}")
            pad = 0.15 * (hi - lo)
            axs[k].set_ylim(lo - pad, hi + pad)
    axs[0].set_ylabel("steering delta [deg]")
    axs[1].set_ylabel("acceleration a [m/s^2]")
    axs[1].set_xlabel("t [s]")
    for a in axs:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    return _save(fig, path)


def states_figure(runs, path, idx, ylabels, title, ref_xy=None):
    offs = _offs(runs, ref_xy)
    fig, axs = plt.subplots(len(idx), 1, figsize=(8, 2.6 * len(idx)), sharex=True)
    axs = np.atleast_1d(axs)
    for k, (i, lab) in enumerate(zip(idx, ylabels)):
        ref_drawn = False
        for r, off in zip(runs, offs):
            y = r["states"][:, i]
            if i == 2:
                y = np.unwrap(y)
            axs[k].plot(r["t"], y, label=_label(r, off))
            if r.get("ref") is not None and not ref_drawn:
                yr = r["ref"][:, i] if i != 2 else np.unwrap(r["ref"][:, i])
                axs[k].plot(r["t"], yr, "k--", lw=1, label="reference")
                ref_drawn = True
                lo, hi = float(np.min(yr)), float(np.max(yr))
        if any(offs) and ref_drawn:  # stay on the reference's range: the diverged run leaves the plot
            m = max(STATE_MARGIN[i], 0.2 * (hi - lo))
            axs[k].set_ylim(lo - m, hi + m)
        axs[k].set_ylabel(lab)
        axs[k].grid(True, alpha=0.3)
        axs[k].legend(fontsize=8)
    axs[0].set_title(title)
    axs[-1].set_xlabel("t [s]")
    return _save(fig, path)


def _clip_to_inside(ax, series, offs, floor):
    """Limit the y axis to the runs that stayed near the reference (when some did not)."""
    inside = [np.nanmax(np.abs(s)) for s, off in zip(series, offs) if not off and len(s)]
    if any(offs) and inside:
        m = max(floor, 1.5 * max(inside))
        ax.set_ylim(-m, m)


def errors_figure(runs, path, ref_xy=None):
    """X, Y and heading errors against the time-indexed reference (Figure 5.7)."""
    offs = _offs(runs, ref_xy)
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    cols = [[], [], []]
    for r, off in zip(runs, offs):
        e = r["states"] - r["ref"]
        for k, v in enumerate((e[:, 4], e[:, 5], np.degrees(wrap(e[:, 2])))):
            axs[k].plot(r["t"], v, label=_label(r, off))
            cols[k].append(v)
    for a, lab, c, floor in zip(axs, ("X error [m]", "Y error [m]", "heading error [deg]"), cols, (0.5, 0.5, 5.0)):
        _clip_to_inside(a, c, offs, floor)
        a.set_ylabel(lab)
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    axs[-1].set_xlabel("t [s]")
    return _save(fig, path)


def cross_track_of(run, ref_xy) -> np.ndarray:
    """The run's distance to the reference path at each state (``run["cross_track"]`` if given)."""
    if run.get("cross_track") is not None:
        return np.asarray(run["cross_track"], dtype=float)
    return cross_track(run["states"][:, 4:6], np.asarray(ref_xy, dtype=float))


def cross_track_figure(runs, ref_xy, path, title="Cross-track (lateral) error"):
    """|cross-track error| over time for every run, log y axis (floor 0.1 mm): centimetres and a
    diverging run's metres on one readable axis."""
    offs = _offs(runs, ref_xy)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    top = 2.0  # at least up to 1 m: the 1 cm / 10 cm / 1 m marks are always on the axis
    for r, off in zip(runs, offs):
        ct = cross_track_of(r, ref_xy)
        finite = ct[np.isfinite(ct)]
        peak = f", max {finite.max():.3g} m" if finite.size else ""
        top = max(top, 3.0 * float(finite.max())) if finite.size else top
        ax.plot(r["t"][: len(ct)], np.maximum(ct, CROSS_TRACK_FLOOR_M), label=_label(r, off) + peak)
    ax.set_yscale("log")
    ax.set_ylim(CROSS_TRACK_FLOOR_M, top)
    for v, txt in ((0.01, "1 cm"), (0.1, "10 cm"), (1.0, "1 m")):
        ax.axhline(v, color="0.6", lw=0.6, ls=":")
        ax.text(1.0, v, f" {txt}", transform=ax.get_yaxis_transform(), va="center", fontsize=7, color="0.4")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|cross-track error| [m] (log scale)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8)
    return _save(fig, path)


def histogram_figure(runs, path, key="step_ms", xlabel="controller step time [ms] (log scale)"):
    """Step-time histogram per run on log-spaced bins and a log x axis; median and p99 in ms."""
    fig, ax = plt.subplots(figsize=(7, 4))
    values = []
    for r in runs:
        v = np.asarray(r.get(key, []), dtype=float)
        values.append(v[np.isfinite(v) & (v > 0)])
    every = np.concatenate(values) if values else np.zeros(0)
    if every.size:
        lo, hi = every.min(), every.max()
        bins = np.geomspace(lo, hi * 1.0001 if hi > lo else lo * 1.01, 60)
        for r, v in zip(runs, values):
            if v.size:
                ax.hist(v, bins=bins, alpha=0.6,
                        label=f"{r['label']}: median {np.median(v):.3f} ms, p99 {np.percentile(v, 99):.3f} ms")
        ax.set_xscale("log")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no step times recorded", ha="center", transform=ax.transAxes)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("steps")
    ax.grid(True, which="both", alpha=0.3)
    return _save(fig, path)


def activity_figure(series, path):
    """Constraint activity over time: ``series`` = [(human label, [(run label, t, v), ...]), ...],
    one panel per label."""
    n = max(1, len(series))
    fig, axs = plt.subplots(n, 1, figsize=(8, 1.9 * n), sharex=True)
    axs = np.atleast_1d(axs)
    for ax, (label, lines) in zip(axs, series):
        for run_label, t, v in lines:
            ax.step(t, v, where="post", label=run_label)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
    if series:
        axs[0].legend(fontsize=8)
    else:
        axs[0].text(0.5, 0.5, "no constraint was active (or no constraint diagnostics recorded)",
                    ha="center", transform=axs[0].transAxes)
    axs[-1].set_xlabel("t [s]")
    return _save(fig, path)


def speed_profile_figure(runs, reference, path, title="Speed profile"):
    """Reference speed and each run's Vx over the reference's arc length (the runs projected on
    the path): the speed the controller planned on an untimed path against what the car did."""
    s = reference.sample(np.linspace(0.0, reference.t_end, 4001))
    xy = np.column_stack([s.x, s.y])
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(s.x), np.diff(s.y)))])
    from scipy.spatial import cKDTree
    tree = cKDTree(xy)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(arc, s.v, "k--", lw=1.5, label="reference speed")
    offs = _offs(runs, xy)
    for r, off in zip(runs, offs):
        pts = r["states"][:, 4:6]
        ok = np.all(np.isfinite(pts), axis=1)
        _, j = tree.query(pts[ok])
        ax.plot(arc[j], r["states"][ok, 0], lw=1.2, label=_label(r, off) + ": Vx")
    ax.set_xlabel("arc length along the reference [m]")
    ax.set_ylabel("speed [m/s]")
    ax.set_title(title)
    if any(offs):
        top = float(np.max(s.v))
        ax.set_ylim(0.0, 1.5 * top + 1.0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def sim_run(result, label: str | None = None) -> dict:
    """A run dict of a :class:`lpv_mpc_av.sim.SimResult` (label: its controller by default)."""
    from lpv_mpc_av.metrics import reference_states
    return {"t": result.t, "states": result.states, "inputs": result.inputs, "label": label or result.cfg.formulation,
            "ref": reference_states(result.reference, result.t), "step_ms": result.step_s * 1e3,
            "aborted": result.aborted}


def speed_figures(runs, reference, out_dir, prefix="") -> list[pathlib.Path]:
    """The speed-profile figure when the reference is an untimed path (its speed planned by the
    controller), else nothing."""
    if not getattr(reference, "untimed", False):
        return []
    return [speed_profile_figure(runs, reference, pathlib.Path(out_dir) / f"{prefix}speed_profile.png",
                                 f"{reference.name}: planned speed and Vx")]


def thesis_figures(runs, ref_xy, out_dir, prefix="", title="Trajectory tracking", limits=None) -> list[pathlib.Path]:
    """The chapter-5 set: path, cross-track error, inputs (with ``limits``), Vx/Vy, yaw/yaw rate,
    X/Y, errors."""
    out = pathlib.Path(out_dir)
    files = [path_figure(runs, ref_xy, out / f"{prefix}path.png", title),
             cross_track_figure(runs, ref_xy, out / f"{prefix}cross_track.png"),
             inputs_figure(runs, out / f"{prefix}inputs.png", limits),
             states_figure(runs, out / f"{prefix}velocities.png", [0, 1], ["Vx [m/s]", "Vy [m/s]"],
                           "Longitudinal and lateral velocity", ref_xy),
             states_figure(runs, out / f"{prefix}yaw.png", [2, 3], ["yaw psi [rad]", "yaw rate [rad/s]"],
                           "Yaw angle and yaw rate", ref_xy),
             states_figure(runs, out / f"{prefix}position.png", [4, 5], ["X [m]", "Y [m]"],
                           "Position over time", ref_xy)]
    if all(r.get("ref") is not None for r in runs):
        files.append(errors_figure(runs, out / f"{prefix}errors.png", ref_xy))
    return files
