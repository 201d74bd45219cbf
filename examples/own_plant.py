"""Your own plant in the closed loop (a kinematic bicycle): `python examples/own_plant.py [OUT_DIR]`."""
import math
import os
import pathlib
import sys

import numpy as np

from av_foundation.params import thesis_preset
from av_foundation.references import make_reference
from av_plant_sim.vehicle import PlantBase
from lpv_mpc_av import plots
from lpv_mpc_av.sim import simulate


class KinematicBicycle(PlantBase):
    """No tyre slip: Vy = 0, yaw rate = Vx tan(delta) / wheelbase; a is the longitudinal acceleration."""
    name, wheelbase = "kinematic bicycle", 2.6

    def reset(self, x0):
        self.x = tuple(float(v) for v in x0)

    def step(self, u, dt):
        self._check_input(u)
        vx, _, psi, _, x, y = self.x
        r = vx * math.tan(u[0]) / self.wheelbase
        self.x = (vx + u[1] * dt, 0.0, psi + r * dt, r, x + vx * math.cos(psi) * dt, y + vx * math.sin(psi) * dt)
        self._check(self.x)  # PlantDomainError below 0.5 m/s: the run ends as failed
        return np.array(self.x)


SHORT = os.environ.get("LPV_MPC_EXAMPLES_SHORT") == "1"
out = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "out/examples/own_plant")
reference = make_reference("lane_change")
result = simulate(reference, thesis_preset("lane_change", "lpv"), plant=KinematicBicycle(), duration=3.0 if SHORT else None)
print(f"{result.metrics['plant']}: cross-track max {result.metrics['cross_track_max_m']:.3f} m")
print("wrote", plots.path_figure([plots.sim_run(result)], reference.path_xy(), out / "path.png"))
