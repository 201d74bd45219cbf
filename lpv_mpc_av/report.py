"""``lpv-mpc report BAG... --out DIR``: offline analysis of recorded runs, without ROS.

Reads each bag with rosbags (:func:`lpv_mpc_av.bag.reader.load_run`), rebuilds the run as arrays
(states at their header stamps, the command applied from the stamp of the state it answered),
computes the same metrics as ``lpv-mpc sim`` (:func:`lpv_mpc_av.metrics.evaluate`) and draws the
thesis's chapter-5 figures with every run overlaid, plus a controller step-time histogram and a
constraint-activity plot from /diagnostics. Writes DIR/report.md, DIR/metrics.json and PNGs.

The reference comes from, in order: ``--scenario``; the bag's metadata custom_data
``lpv_mpc_av.scenario`` (written by ``lpv-mpc run --bag``) or a recorded /reference/scenario string; the recorded
/reference/full_path (time-stamped poses, as a spline).
"""
from __future__ import annotations

import json
import pathlib
import sys

import numpy as np

from av_foundation.params import Constraints, VehicleParams


class ReportError(RuntimeError):
    pass


def configure_parser(p):
    p.add_argument("bags", nargs="+", help="bag directories (rosbag2 MCAP)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--scenario", default=None,
                   help="reference scenario (ramp, parabola, u_shape, lane_change or CSV); default: from the bag")
    p.add_argument("--labels", default=None, help="comma-separated run labels (default: from the bags)")


def _scenario_of(run) -> str | None:
    from lpv_mpc_av.bag.replay_check import bag_scenario
    spec = bag_scenario(run.path)
    if spec:
        return spec
    for _t, msg in run.messages.get("/reference/scenario", []):
        return msg.data
    return None


def _reference_from_full_path(run):
    from av_foundation.references import SplinePath
    from av_foundation.ros import topics as T
    items = run.messages.get(T.FULL_PATH) or []
    if not items:
        raise ReportError(f"{run.path}: no reference: give --scenario (the bag has no /reference/full_path)")
    msg = items[-1][1]
    # pose stamps relative to the run's origin (contract item 7), in integer ns first
    t = np.array([(p.header.stamp.sec * 1_000_000_000 + p.header.stamp.nanosec - run.t0_ns) * 1e-9
                  for p in msg.poses])
    x = np.array([p.pose.position.x for p in msg.poses])
    y = np.array([p.pose.position.y for p in msg.poses])
    if len(t) < 2:
        raise ReportError(f"{run.path}: /reference/full_path has fewer than 2 poses")
    if np.all(np.diff(t) > 0):
        return SplinePath(x, y, t=t, name="recorded path")
    raise ReportError(f"{run.path}: /reference/full_path poses are not time-stamped: give --scenario")


def run_arrays(run) -> dict:
    """States at their header stamps and the command in force at each state (zero-order hold)."""
    st = run.state
    if len(st) < 2:
        raise ReportError(f"{run.path}: fewer than 2 /vehicle/state messages")
    order = np.argsort(st.stamp, kind="stable")
    t = st.stamp[order]
    keep = np.concatenate([[True], np.diff(t) > 0])  # drop duplicate stamps
    order, t = order[keep], t[keep]
    states = st.as_matrix()[order]
    cm = run.command
    if len(cm) == 0:
        raise ReportError(f"{run.path}: no /control/command messages")
    corder = np.argsort(cm.stamp, kind="stable")
    cst, delta, acc = cm.stamp[corder], cm.delta[corder], cm.a[corder]
    idx = np.searchsorted(cst, t[:-1] + 1e-12, side="right") - 1
    valid = idx >= 0
    first = int(np.argmax(valid)) if valid.any() else len(idx)
    inputs = np.column_stack([delta[np.maximum(idx, 0)], acc[np.maximum(idx, 0)]])
    # start at the first state with a command
    return {"t": t[first:] - t[first], "t0": float(t[first]), "states": states[first:],
            "inputs": inputs[first:]}


def analyse(bag_dirs, scenario=None, labels=None):
    from lpv_mpc_av import metrics as M
    from lpv_mpc_av.bag.reader import load_run
    from lpv_mpc_av.bag.errors import BagError
    from av_foundation.references import ReferenceError, make_reference
    runs, reference = [], None
    for i, bag in enumerate(bag_dirs):
        try:
            run = load_run(bag)
        except BagError as exc:
            raise ReportError(str(exc)) from None
        spec = scenario or _scenario_of(run)
        try:
            ref = make_reference(spec) if spec else _reference_from_full_path(run)
        except ReferenceError as exc:
            raise ReportError(f"{bag}: {exc}") from None
        reference = reference or ref
        arr = run_arrays(run)
        # the MPC step (same meaning as step_ms in lpv-mpc sim); older bags: the node's whole step
        _, step_ms = run.diagnostic("mpc_step_ms")
        if not step_ms.size:
            _, step_ms = run.diagnostic("step_ms")
        _, solve_ms = run.diagnostic("solve_ms")
        _, fails = run.diagnostic("qp_failures")
        label = (labels[i] if labels and i < len(labels) else None) or _label(run) or pathlib.Path(bag).name
        m = M.evaluate(arr["t"], arr["states"], arr["inputs"], ref, Constraints(), VehicleParams(),
                       step_s=step_ms[np.isfinite(step_ms)] * 1e-3 if step_ms.size else None,
                       qp_failures=int(np.nanmax(fails)) if fails.size and np.isfinite(fails).any() else 0)
        m["scenario"], m["bag"], m["label"] = getattr(ref, "name", str(spec)), str(bag), label
        from lpv_mpc_av.bag.replay_check import CUSTOM_ABORTED_KEY, bag_custom
        m["aborted"] = bag_custom(bag, CUSTOM_ABORTED_KEY) or ""
        arr.update(label=label, ref=M.reference_states(ref, arr["t"]), metrics=m, run=run,
                   step_ms=step_ms, solve_ms=solve_ms)
        runs.append(arr)
    return runs, reference


def _label(run) -> str | None:
    for d in run.diagnostics:
        f = d.values.get("formulation")
        if f:
            return f
    return None


def diagnostics_figure(runs, path):
    """Constraint activity over time: the controller's 'active_*' and slack diagnostics."""
    from lpv_mpc_av import plots
    plt = plots.plt
    keys = sorted({k for r in runs for _, k in r["run"].diagnostic_keys()
                   if k.startswith("active_") or k.startswith("soft_") or k in ("fallbacks", "deadline_misses")})
    fig, axs = plt.subplots(max(1, len(keys)), 1, figsize=(8, 1.8 * max(1, len(keys))), sharex=True)
    axs = np.atleast_1d(axs)
    for ax, k in zip(axs, keys):
        for r in runs:
            t, v = r["run"].diagnostic(k)
            if t.size:
                ax.step(t - t[0], v, where="post", label=r["label"])
        ax.set_ylabel(k, fontsize=8)
        ax.grid(True, alpha=0.3)
    if keys:
        axs[0].legend()
    else:
        axs[0].text(0.5, 0.5, "no constraint diagnostics recorded", ha="center")
    axs[-1].set_xlabel("t [s]")
    return plots._save(fig, path)


def write_report(runs, reference, out) -> pathlib.Path:
    from lpv_mpc_av import plots
    from lpv_mpc_av.compare import table
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figs = plots.thesis_figures(runs, reference.path_xy(), out, title=f"{reference.name}: "
                                + " vs ".join(r["label"] for r in runs))
    figs.append(plots.histogram_figure([{"label": r["label"], "step_ms": r["step_ms"]} for r in runs],
                                       out / "step_time_hist.png"))
    figs.append(diagnostics_figure(runs, out / "constraint_activity.png"))
    metrics = [r["metrics"] for r in runs]
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    lines = [f"# Run report: {reference.name}", "",
             "| run | bag |", "|---|---|"] + [f"| {r['label']} | `{r['metrics']['bag']}` |" for r in runs]
    lines += ["", table([(r["label"], r["metrics"]) for r in runs]), ""]
    lines += [f"![{f.stem}]({f.name})" for f in figs]
    md = out / "report.md"
    md.write_text("\n".join(lines) + "\n")
    return md


def run(args) -> int:
    labels = [s.strip() for s in args.labels.split(",")] if args.labels else None
    try:
        runs, reference = analyse(args.bags, args.scenario, labels)
        md = write_report(runs, reference, args.out)
    except ReportError as exc:
        print(f"lpv-mpc report: error: {exc}", file=sys.stderr)
        return 2
    from lpv_mpc_av.compare import table
    print(table([(r["label"], r["metrics"]) for r in runs]))
    print(f"wrote {md} and figures in {md.parent}")
    return 0
