"""Default vs robust weights (not a test: prints one markdown table).

Every (scenario, plant) closed loop with the shipped controller (``--preset default``:
config/controller.yaml, Np = 30, Nc = 15) and each weight set, on the process pool: the thesis
fitness (the tuning cost, penalties as in ``lpv-mpc tune``), cross-track RMS / max [m] and the
outcome. Plants are ``--plants`` ensemble groups (lpv_mpc_av.ensemble), the first being the
nominal plant (the controller's own model) by default.

Usage: python bench/robust_weights.py [--weights default,robust] [--scenarios ramp,parabola,u_shape,lane_change]
       [--plants "linear;cr-st:2;linear:servo=0.1,delay=0.05"] [--duration T] [--workers 2]
"""
import argparse
import concurrent.futures as cf
import multiprocessing
import os


def case(args):
    scenario, plant, weights_name, duration = args
    from av_foundation.params import default_controller_config, load_weights
    from lpv_mpc_av.tune import ClosedLoopFitness
    cfg = default_controller_config().replace(formulation="lpv")
    w = cfg.weights if weights_name == "default" else load_weights(weights_name, scenario)
    fit = ClosedLoopFitness(scenario, cfg, duration=duration, plant=None if plant.is_default else plant)
    r = fit.evaluate(w.vector())
    m = r.get("metrics") or {}
    return {"scenario": scenario, "plant": plant.label(), "weights": weights_name, "fitness": r["fitness"],
            "rms": m.get("cross_track_rms_m", float("nan")), "max": m.get("cross_track_max_m", float("nan")),
            "outcome": (r.get("reason") or "completed").split(":")[0]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="default,robust", help="'default' (config/controller.yaml) or --weights specs")
    ap.add_argument("--scenarios", default="ramp,parabola,u_shape,lane_change")
    ap.add_argument("--plants", default="linear;cr-st:2;linear:servo=0.1,delay=0.05")
    ap.add_argument("--duration", type=float, default=None, help="simulated time (default: each scenario's)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    args = ap.parse_args()
    from lpv_mpc_av.ensemble import parse_ensemble
    plants = parse_ensemble(args.plants).members
    weights = args.weights.split(",")
    cases = [(s, p, w, args.duration) for s in args.scenarios.split(",") for p in plants for w in weights]
    with cf.ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as ex:
        rows = list(ex.map(case, cases))
    print(f"# preset default (config/controller.yaml), duration {args.duration or 'the scenario'}'s; "
          f"fitness = lpv-mpc tune's cost (penalties: diverged 1e6 x (2 - completed fraction))")
    print("| scenario | plant | " + " | ".join(f"{w}: fitness | {w}: cross-track RMS / max [m]" for w in weights) + " |")
    print("|---|---|" + "---:|---:|" * len(weights))
    for i in range(0, len(rows), len(weights)):
        group = rows[i:i + len(weights)]
        cells = []
        for r in group:
            out = "" if r["outcome"] == "completed" else f" ({r['outcome']})"
            cells += [f"{r['fitness']:.4g}", f"{r['rms']:.3f} / {r['max']:.3f}{out}"]
        print(f"| {group[0]['scenario']} | {group[0]['plant']} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
