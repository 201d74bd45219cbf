"""Tune two weights (the position weights q_X, q_Y) with PSO, the other six kept at the thesis's.

    python examples/tune_two_weights.py [OUT_DIR]
"""
import os
import pathlib
import sys

import numpy as np

from av_foundation.params import THESIS_WEIGHTS, thesis_preset
from lpv_mpc_av.pso_run import run_pso
from lpv_mpc_av.tune import ClosedLoopFitness

SHORT = os.environ.get("LPV_MPC_EXAMPLES_SHORT") == "1"
out = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "out/examples/tune")

fitness = ClosedLoopFitness("parabola", thesis_preset("parabola", "lpv"), duration=2.0 if SHORT else 20.0)
thesis = THESIS_WEIGHTS["parabola"].vector()  # q (Vx, Vy, psi, psidot, X, Y), then r (d delta, d a)


def objective(x):  # x = (q_X, q_Y)
    return fitness(np.concatenate([thesis[:4], x, thesis[6:]]))


result = run_pso(objective, [1.0, 1.0], [100.0, 100.0], swarm_size=3 if SHORT else 8,
                 max_iterations=1 if SHORT else 5, seed=0, out_dir=out, names=["q_X", "q_Y"],
                 progress=False, overwrite=True)
print(f"best q_X = {result.x[0]:.3f}, q_Y = {result.x[1]:.3f}: fitness {result.f:.4f} "
      f"(thesis's {thesis[4]:.3f}, {thesis[5]:.3f}: {objective(thesis[4:6]):.4f})")
print(f"wrote {out}/history.csv, {out}/convergence.png")
