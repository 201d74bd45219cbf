"""Compile every kernel once, into the kernel cache (``python -m lpv_mpc_av.tools.warm_cache``).

numba compiles a kernel on its first call and keeps the machine code in the cache of
:mod:`av_foundation.compiled`; without this step the first node or closed loop of a fresh install
spends a minute compiling before its first command. ``make`` runs it when it builds a venv. It runs
a short closed loop of every formulation, discretisation and plant family (the calls that compile
the kernels with the argument types the runs use) and prints what it took; nothing is written but
the cache. Exit 0 also when numba is absent (nothing to compile).
"""
from __future__ import annotations

import sys
import time

FORMULATIONS = ("lpv", "lpv-thesis", "ltv", "lti", "nmpc")
DISCRETISATIONS = ("euler", "rk4", "zoh")
PLANTS = ("linear", "pacejka", "cr-st", "cr-std", "cr-mb")
DURATION_S = 0.3


def warm(out=sys.stdout) -> float:
    """Run the warm-up loops; the wall time they took [s]."""
    import dataclasses

    from av_foundation import compiled
    from av_foundation.params import default_controller_config, plant_config, thesis_preset
    from av_foundation.references import make_reference
    from lpv_mpc_av.sim import simulate
    t0 = time.perf_counter()
    if not compiled.COMPILED:
        print("warm_cache: numba is not in use (LPV_MPC_KERNELS=numpy or not installed): nothing to compile", file=out)
        return 0.0
    runs = [("u_shape", thesis_preset("u_shape", f), "linear", "euler") for f in FORMULATIONS]
    base = default_controller_config()
    runs += [("lane_change", base, "linear", d) for d in DISCRETISATIONS]       # the default, untimed path
    runs += [("lane_change", base, p, "euler") for p in PLANTS[1:]]
    runs += [("lane_change", base.replace(mpc=dataclasses.replace(base.mpc, actuation_delay=0.05, servo_tau=0.05,
                                                                   disturbance_gain=0.5)), "linear", "euler")]
    import numpy as np

    from av_foundation.references import UntimedPath
    s = np.linspace(0.0, 200.0, 101)
    runs += [(UntimedPath(s, 10.0 * np.sin(s / 40.0), name="warm-up path"), base, "linear", "euler")]  # speed planner
    for scenario, cfg, plant, disc in runs:
        cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, discretisation=disc))
        ref = make_reference(scenario) if isinstance(scenario, str) else scenario
        simulate(ref, cfg, duration=DURATION_S, plant=plant_config(plant), compute_metrics=False)
    took = time.perf_counter() - t0
    print(f"warm_cache: {len(runs)} closed loops compiled into {compiled.CACHE_DIR or 'memory (cache not writable)'} "
          f"in {took:.1f} s", file=out)
    return took


def main(argv=None) -> int:
    warm()
    return 0


if __name__ == "__main__":
    sys.exit(main())
