"""``lpv-mpc compare``: every controller on one scenario, one markdown table.

``--out DIR`` writes the table to DIR/compare.md and the metrics to DIR/metrics.json; ``--plot``
(default DIR: out/compare/<scenario>) draws every controller in one set of figures: path.png,
cross_track.png (log axis), inputs.png (with the limits) and, for an untimed path,
speed_profile.png (the planned speed against each run's Vx over the arc length); compare.md links
them.
"""
from __future__ import annotations

import json
import pathlib
import sys

from av_foundation.params import CONTROLLERS, ParameterError
from av_foundation.exit_codes import EXIT_RUN_FAILED
from lpv_mpc_av.sim_cli import add_config_arguments, add_plant_arguments, build_config, build_plant
from av_foundation.references import ReferenceError, make_reference

COLUMNS = [("cross_track_rms_m", "cross-track RMS [m]", "{:.4f}"), ("cross_track_max_m", "cross-track max [m]", "{:.4f}"),
           ("position_max_m", "position max [m]", "{:.3f}"), ("heading_rms_deg", "heading RMS [deg]", "{:.3f}"),
           ("fitness", "fitness", "{:.2f}"), ("qp_failures", "QP failures", "{:d}"),
           ("step_ms_median", "step median [ms]", "{:.3f}"), ("step_ms_p99", "step p99 [ms]", "{:.3f}")]


def configure_parser(p):
    add_config_arguments(p)
    add_plant_arguments(p)
    p.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma-separated list")
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write the table (DIR/compare.md) and metrics (DIR/metrics.json) there")
    p.add_argument("--plot", action="store_true",
                   help="also draw path, cross-track, inputs (and, for an untimed path, speed-profile) figures of "
                        "all controllers in DIR (default out/compare/<scenario>)")


def table(rows) -> str:
    head = "| controller | " + " | ".join(c[1] for c in COLUMNS) + " | outcome |"
    sep = "|---|" + "---:|" * len(COLUMNS) + "---|"
    lines = [head, sep]
    for name, m in rows:
        cells = [fmt.format(m[k]) if k in m else "-" for k, _, fmt in COLUMNS]
        viol = max(m.get("max_violation", {}).values() or [0.0])
        outcome = m.get("aborted") or ("completed" + (f", constraint violation {viol:.3g}" if viol > 1e-4 else ""))
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {outcome} |")
    return "\n".join(lines)


def controllers_of(spec: str) -> list[str]:
    """The --controllers list: at least one, each a known controller, none twice."""
    names = [c.strip() for c in str(spec).split(",") if c.strip()]
    unknown = [n for n in names if n not in CONTROLLERS]
    if not names or unknown or len(set(names)) != len(names):
        raise ParameterError(f"--controllers {spec!r}: a comma-separated list of distinct controllers from "
                             f"{', '.join(CONTROLLERS)}" + (f" (unknown: {', '.join(unknown)})" if unknown else ""))
    return names


def compare(args):
    from lpv_mpc_av.sim import simulate
    from lpv_mpc_av.sim_cli import check_duration
    check_duration(args.duration)
    names = controllers_of(args.controllers)
    reference = make_reference(args.scenario, speed=args.speed)
    rows, results = [], []
    preset = None
    for name in names:
        cfg, preset = build_config(args, name)
        plant, cfg, plant_vehicle = build_plant(args, cfg)
        results.append(simulate(reference, cfg, duration=args.duration, plant=plant, plant_vehicle=plant_vehicle))
        rows.append((name, results[-1].metrics))
    return reference, cfg, preset, rows, results


def out_dir(args) -> pathlib.Path | None:
    """--out, or with --plot alone out/compare/<scenario>; None when neither is given."""
    if getattr(args, "out", None):
        return pathlib.Path(args.out)
    if getattr(args, "plot", False):
        return pathlib.Path("out/compare") / pathlib.Path(str(args.scenario)).stem
    return None


def write_outputs(out: pathlib.Path, heading: str, rows, results, plot: bool) -> list[pathlib.Path]:
    """DIR/compare.md (heading, table, figures), DIR/metrics.json and, with ``plot``, the figures."""
    out.mkdir(parents=True, exist_ok=True)
    figs = []
    if plot:
        from lpv_mpc_av import plots
        runs = [plots.sim_run(r, name) for (name, _), r in zip(rows, results)]
        reference = results[0].reference
        ref_xy = reference.path_xy()
        title = f"{reference.name}: " + " vs ".join(name for name, _ in rows)
        figs = [plots.path_figure(runs, ref_xy, out / "path.png", title),
                plots.cross_track_figure(runs, ref_xy, out / "cross_track.png"),
                plots.inputs_figure(runs, out / "inputs.png", results[0].cfg.constraints)]
        figs += plots.speed_figures(runs, reference, out)
    (out / "metrics.json").write_text(json.dumps([dict(m, controller=n) for n, m in rows], indent=2, default=str))
    md = [f"# {heading}", "", table(rows), ""] + [f"![{f.stem}]({f.name})" for f in figs]
    (out / "compare.md").write_text("\n".join(md) + "\n")
    return figs


def run(args) -> int:
    try:
        out = out_dir(args)
        if out is not None:
            from lpv_mpc_av.sim_cli import prepare_out
            prepare_out(out)
        reference, cfg, preset, rows, results = compare(args)
    except (ReferenceError, ParameterError, FileNotFoundError) as exc:
        print(f"lpv-mpc compare: error: {exc}", file=sys.stderr)
        return 2
    heading = (f"{reference.name}, plant {rows[0][1].get('plant', 'linear') if rows else '-'}, {preset} preset: Ts = {cfg.mpc.ts} s, Np = {cfg.mpc.horizon}, Nc = {cfg.mpc.control_horizon}, "
               f"Q = diag{tuple(cfg.weights.q)}, R = diag{tuple(cfg.weights.r)}")
    print(heading + "\n")
    print(table(rows))
    if out is not None:
        figs = write_outputs(out, heading, rows, results, args.plot)
        print(f"wrote {out / 'compare.md'}, {out / 'metrics.json'}" + (f" and {len(figs)} figures" if figs else ""))
    failed = [name for name, m in rows if m.get("aborted")]
    if failed:  # as `lpv-mpc run`: a run that diverged or left the model's domain is a failed run
        print(f"lpv-mpc compare: failed runs: {', '.join(failed)} (exit {EXIT_RUN_FAILED})", file=sys.stderr)
        return EXIT_RUN_FAILED
    return 0
