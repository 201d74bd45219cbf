"""``lpv-mpc compare``: every controller on one scenario, one markdown table."""
from __future__ import annotations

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
    rows = []
    preset = None
    for name in names:
        cfg, preset = build_config(args, name)
        plant, cfg, plant_vehicle = build_plant(args, cfg)
        rows.append((name, simulate(reference, cfg, duration=args.duration, plant=plant,
                                    plant_vehicle=plant_vehicle).metrics))
    return reference, cfg, preset, rows


def run(args) -> int:
    try:
        reference, cfg, preset, rows = compare(args)
    except (ReferenceError, ParameterError, FileNotFoundError) as exc:
        print(f"lpv-mpc compare: error: {exc}", file=sys.stderr)
        return 2
    print(f"{reference.name}, plant {rows[0][1].get('plant', 'linear') if rows else '-'}, {preset} preset: Ts = {cfg.mpc.ts} s, Np = {cfg.mpc.horizon}, Nc = {cfg.mpc.control_horizon}, "
          f"Q = diag{tuple(cfg.weights.q)}, R = diag{tuple(cfg.weights.r)}\n")
    print(table(rows))
    failed = [name for name, m in rows if m.get("aborted")]
    if failed:  # as `lpv-mpc run`: a run that diverged or left the model's domain is a failed run
        print(f"lpv-mpc compare: failed runs: {', '.join(failed)} (exit {EXIT_RUN_FAILED})", file=sys.stderr)
        return EXIT_RUN_FAILED
    return 0
