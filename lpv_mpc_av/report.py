"""``lpv-mpc report BAG... --out DIR``: offline analysis of recorded runs, without ROS.

Reads each bag with rosbags (:func:`lpv_mpc_av.bag.reader.load_run`), rebuilds the run as arrays
(states at their header stamps, the command applied from the stamp of the state it answered),
computes the same metrics as ``lpv-mpc sim`` (:func:`lpv_mpc_av.metrics.evaluate`) and draws the
thesis's chapter-5 figures with every run overlaid (:mod:`lpv_mpc_av.plots`: the path, the
cross-track error on a log axis, the inputs with their limits, the states and errors; a run that
diverged leaves axes kept on the reference), plus a controller step-time histogram (log axis, ms)
and a constraint-activity plot from /diagnostics and controller/debug (constraints that were never
active are left out). Writes DIR/report.md, DIR/metrics.json and PNGs; report.md opens with the
scenario and each run's settings (controller, Np, Nc, Ts, Q, R, limits, plant, mode) as the bag
recorded them (the controller's parameters in the bag's custom_data, written by ``lpv-mpc run --bag``).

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
                   step_ms=step_ms, solve_ms=solve_ms, aborted=m["aborted"], settings=recorded_settings(bag))
        runs.append(arr)
    return runs, reference


def _label(run) -> str | None:
    for d in run.diagnostics:
        f = d.values.get("formulation")
        if f:
            return f
    return None


ACTIVITY_LABELS = {  # controller/debug keys (lpv_mpc_controller.status.step_values) -> what they mean
    "active_delta": "steering limit: planned steps at it",
    "active_ddelta": "steering-rate limit: planned steps at it",
    "active_daccel": "accel.-rate limit: planned steps at it",
    "active_soft_vx": "Vx soft bound active: slack [m/s]",
    "active_soft_vy": "Vy soft bound active: slack [m/s]",
    "active_soft_accel": "accel. soft bound active: slack [m/s^2]",
    "fallback_count": "fallback plans (count)",
    "fallbacks": "fallback plans (count)",
    "deadline_misses": "deadline misses (count)",
}
NOISE = 1e-9  # a series whose largest |value| is below this never showed an active constraint


def activity_label(key: str) -> str:
    """The human name of a constraint diagnostic (``active_soft_vx`` -> "Vx soft bound active ...")."""
    if key in ACTIVITY_LABELS:
        return ACTIVITY_LABELS[key]
    return key.removeprefix("active_").replace("soft_", "soft bound ").replace("_", " ")


def activity_series(runs) -> list:
    """[(label, [(run label, t, value), ...])] of the constraint diagnostics that were ever active
    (max |value| >= NOISE in some run): a panel of solver noise only says nothing."""
    keys = sorted({k for r in runs for _, k in r["run"].diagnostic_keys()
                   if k.startswith(("active_", "soft_")) or k in ("fallbacks", "fallback_count", "deadline_misses")})
    series = []
    for k in keys:
        lines = []
        for r in runs:
            t, v = r["run"].diagnostic(k)
            if t.size:
                lines.append((r["label"], t - t[0], v))
        if any(np.nanmax(np.abs(v), initial=0.0) >= NOISE for _, _, v in lines):
            series.append((activity_label(k), lines))
    return series


def diagnostics_figure(runs, path):
    """Constraint activity over time: the controller's 'active_*' and slack diagnostics."""
    from lpv_mpc_av import plots
    return plots.activity_figure(activity_series(runs), path)


def recorded_settings(bag) -> dict:
    """The run's settings as the bag recorded them: ``cfg`` (a ControllerConfig of the controller's
    parameters in custom_data, None when not recorded), ``plant`` and ``mode`` (None when not recorded)."""
    from lpv_mpc_av.bag.contract import MODE_KEY
    from lpv_mpc_av.bag.replay_check import CUSTOM_PLANT_KEY, bag_controller_params, bag_custom
    from av_foundation.params import ParameterError, controller_config_from_params
    params = bag_controller_params(bag)
    try:
        cfg = controller_config_from_params(params) if params else None
    except (ParameterError, TypeError, ValueError):
        cfg = None
    return {"cfg": cfg, "plant": bag_custom(bag, CUSTOM_PLANT_KEY), "mode": bag_custom(bag, MODE_KEY)}


def scenario_text(reference, runs) -> list[str]:
    """The report's opening: what the reference is and how long each run lasted."""
    doc = (type(reference).__doc__ or "").strip().splitlines()
    what = doc[0] if doc and type(reference).__name__ not in ("SplinePath", "UntimedPath") else "a path"
    s = reference.sample(np.linspace(0.0, reference.t_end, 2001))
    lines = [f"## Scenario: {reference.name}", "",
             f"{what.rstrip('.')}: {reference.length():.0f} m of path over {reference.t_end:.1f} s, reference "
             f"speed {np.min(s.v):.1f}..{np.max(s.v):.1f} m/s. The tracking figures overlay "
             + ", ".join(f"{r['label']} ({r['t'][-1]:.1f} s" + (f", {r['aborted']}" if r.get("aborted") else "")
                         + ")" for r in runs) + "."]
    return lines


def settings_table(runs) -> list[str]:
    """One row per run: the recorded controller settings, plant and mode."""
    def vec(v):
        return "diag(" + ", ".join(f"{x:g}" for x in v) + ")"
    lines = ["## Run settings (recorded in the bags)", "",
             "| run | controller | Np | Nc | Ts [s] | prediction | Q (Vx, Vy, psi, psidot, X, Y) | R (d delta, d a) "
             "| steering / accel. limits | plant | mode |", "|---|---|---:|---:|---:|---|---|---|---|---|---|"]
    for r in runs:
        st = r.get("settings") or {}
        cfg = st.get("cfg")
        plant, mode = st.get("plant") or "not recorded", st.get("mode") or "not recorded"
        if cfg is None:
            lines.append(f"| {r['label']} | not recorded |  |  |  |  |  |  |  | {plant} | {mode} |")
            continue
        m, c = cfg.mpc, cfg.constraints
        lines.append(f"| {r['label']} | {cfg.formulation} | {m.horizon} | {m.control_horizon} | {m.ts:g} | "
                     f"{m.discretisation} | {vec(cfg.weights.q)} | {vec(cfg.weights.r)} | "
                     f"+-{np.degrees(c.delta_max):.3g} deg / {c.accel_min:g}..{c.accel_max:g} m/s^2 | {plant} | {mode} |")
    return lines


def write_report(runs, reference, out) -> pathlib.Path:
    from lpv_mpc_av import plots
    from lpv_mpc_av.compare import table
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfgs = [(r.get("settings") or {}).get("cfg") for r in runs]
    limits = next((c.constraints for c in cfgs if c is not None), Constraints())
    figs = plots.thesis_figures(runs, reference.path_xy(), out, title=f"{reference.name}: "
                                + " vs ".join(r["label"] for r in runs), limits=limits)
    figs.append(plots.histogram_figure([{"label": r["label"], "step_ms": r["step_ms"]} for r in runs],
                                       out / "step_time_hist.png"))
    figs.append(diagnostics_figure(runs, out / "constraint_activity.png"))
    metrics = [r["metrics"] for r in runs]
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    lines = [f"# Run report: {reference.name}", ""] + scenario_text(reference, runs) + [""]
    lines += settings_table(runs) + [""]
    lines += ["| run | bag |", "|---|---|"] + [f"| {r['label']} | `{r['metrics']['bag']}` |" for r in runs]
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
