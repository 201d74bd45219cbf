"""How the default horizon was chosen (not a test): the double lane change (ISO 3888-1 style,
15 m/s, 3.5 m offset) and the thesis scenarios for several (Np, Nc), thesis ramp weights, Ts 0.05 s.
Prints cross-track max per scenario; the shipped default (config/controller.yaml) is Np=30, Nc=15.
``--measurements`` also writes the table into docs/measurements.md (block horizon_study).
Usage: python bench/horizon_study.py [--controllers lpv,nmpc] [--weights ramp] [--measurements]"""
import argparse
import sys

from av_foundation.params import THESIS_WEIGHTS, ControllerConfig, MPCSettings
from lpv_mpc_av.sim import simulate
from av_foundation.references import make_reference
from lpv_mpc_av.tools.doc_blocks import bench_command, recorded

GRID = [(10, 10), (20, 10), (20, 20), (30, 10), (30, 15), (30, 30), (40, 10), (40, 20)]
SCENARIOS = ("lane_change", "ramp", "parabola", "u_shape")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="lpv,nmpc")
    ap.add_argument("--weights", default="ramp", choices=sorted(THESIS_WEIGHTS))
    ap.add_argument("--measurements", action="store_true", help="also write the table into docs/measurements.md")
    args = ap.parse_args()
    with recorded("horizon_study", bench_command("bench/horizon_study.py", sys.argv[1:]), args.measurements):
        report(args)


def report(args):
    print(f"# cross-track max [m] (step median [ms]); weights: thesis {args.weights}; '-' = diverged")
    print("| controller | Np | Nc | " + " | ".join(SCENARIOS) + " |")
    print("|---|---:|---:|" + "---:|" * len(SCENARIOS))
    for name in args.controllers.split(","):
        for n, nc in GRID:
            cells = []
            for sc in SCENARIOS:
                cfg = ControllerConfig(formulation=name, weights=THESIS_WEIGHTS[args.weights],
                                       mpc=MPCSettings(horizon=n, control_horizon=nc))
                r = simulate(make_reference(sc), cfg)
                m = r.metrics
                cells.append("diverged" if r.aborted else f"{m['cross_track_max_m']:.3f} ({m['step_ms_median']:.2f})")
            print(f"| {name} | {n} | {nc} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
