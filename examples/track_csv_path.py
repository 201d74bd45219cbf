"""Track your own path (a CSV of X,Y waypoints, speed planned by the controller) on a CommonRoad plant.

    python examples/track_csv_path.py [OUT_DIR] [PATH.csv]
"""
import os
import pathlib
import sys

from av_foundation.params import default_controller_config, plant_config
from av_foundation.references import make_reference
from av_plant_sim.plants import equivalent_vehicle
from lpv_mpc_av import plots
from lpv_mpc_av.sim import simulate

SHORT = os.environ.get("LPV_MPC_EXAMPLES_SHORT") == "1"
out = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "out/examples/csv")
csv = sys.argv[2] if len(sys.argv) > 2 else pathlib.Path(__file__).with_name("s_curve.csv")

reference = make_reference(str(csv), speed=8.0)   # X,Y columns: untimed, target speed 8 m/s
plant = plant_config("cr-st", "2")                # CommonRoad single-track model, BMW 320i
cfg = default_controller_config()                 # config/controller.yaml
cfg = cfg.replace(vehicle=equivalent_vehicle(plant, cfg.vehicle))  # the controller's model of that car
result = simulate(reference, cfg, plant=plant, duration=4.0 if SHORT else None)
m = result.metrics
print(f"{reference.name} on {m['plant']}: cross-track max {m['cross_track_max_m']:.3f} m"
      + (f" [{result.aborted}]" if result.aborted else ""))

run = plots.sim_run(result)
files = [plots.path_figure([run], reference.path_xy(), out / "path.png", f"{reference.name} on {m['plant']}"),
         plots.cross_track_figure([run], reference.path_xy(), out / "cross_track.png")]
files += plots.speed_figures([run], result.reference, out)  # the planned speed against Vx
print("wrote", ", ".join(str(f) for f in files))
