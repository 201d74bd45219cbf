"""av_foundation: what every role of the package shares, and imports nothing else of it.

- the vehicle model (:mod:`.model`: state/input layout, dynamics, LPV form, Jacobian, the one
  integrator; :mod:`.linearisation`: the same on arrays), its parameters (:mod:`.params`), the
  scenarios (:mod:`.references`), waypoints (:mod:`.waypoints`) and path planning (:mod:`.path_plan`);
- the compiler of every kernel (:mod:`.compiled`);
- the ROS contract (:mod:`.ros`: topics and QoS, parameter specs, node life cycle, message
  conversions, command types). Only :mod:`av_foundation.ros` imports ROS modules.

The role packages (``av_plant_sim``, ``reference_publisher``, ``lpv_mpc_controller``) import this one
and never each other; ``lpv_mpc_av`` (closed loop, tuning, bags, reports, CLI) sits on top.
"""
__version__ = "0.1.0"

import os as _os

# The controller multiplies tiny matrices: BLAS thread pools only add latency (and contention
# with the other nodes or PSO workers). Set before numpy is imported; users may override.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
