"""Track a thesis scenario (the U-shape) with the LPV-MPC and the linear MPC, and plot both.

    python examples/track_thesis_scenario.py [OUT_DIR]
"""
import os
import pathlib
import sys

from av_foundation.params import thesis_preset
from av_foundation.references import make_reference
from lpv_mpc_av import plots
from lpv_mpc_av.sim import simulate

SHORT = os.environ.get("LPV_MPC_EXAMPLES_SHORT") == "1"  # the test suite runs a few seconds only
out = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "out/examples/thesis")

reference = make_reference("u_shape")  # also: ramp, parabola, lane_change
runs = []
for controller in ("lpv", "lti"):
    cfg = thesis_preset("u_shape", controller)  # Np = Nc = 10, Ts = 0.05 s, the thesis's weights
    result = simulate(reference, cfg, duration=3.0 if SHORT else None)
    m = result.metrics
    print(f"{controller}: cross-track max {m['cross_track_max_m']:.3f} m, RMS {m['cross_track_rms_m']:.3f} m"
          + (f" [{result.aborted}]" if result.aborted else ""))
    runs.append(plots.sim_run(result))

files = plots.thesis_figures(runs, reference.path_xy(), out, title="U-shape: LPV-MPC vs linear MPC",
                             limits=cfg.constraints)
print("wrote", ", ".join(str(f) for f in files))
