"""The OSQP internals the controller step relies on (pinned: osqp>=1.0,<2 in setup.py).

lpv_mpc_controller/mpc.py talks to OSQP 1.x's compiled solver object, the private attribute
``OSQP._solver`` (its Python wrapper's update/solve cost more than the warm-started solve of these
small QPs), and changes the time limit through it. This test fails when an OSQP release changes
that object, so the pin is revisited instead of the fast path silently falling back.
"""
import numpy as np
import osqp

from av_foundation.params import thesis_preset
from lpv_mpc_controller.mpc import MPC

NEEDED = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution", "get_settings",
          "update_settings")


def test_osqp_version_is_inside_the_pin():
    assert int(osqp.__version__.split(".")[0]) == 1, osqp.__version__


def test_the_compiled_solver_calls_exist_and_the_fast_path_uses_them():
    mpc = MPC(thesis_preset("ramp"))
    ext = getattr(mpc.solver, "_solver", None)
    assert ext is not None, "osqp.OSQP has no _solver: mpc.py's fast path would fall back"
    missing = [n for n in NEEDED if not hasattr(ext, n)]
    assert not missing, f"OSQP's compiled solver lacks {missing}"
    assert mpc._qp.ext is ext
    s = ext.get_settings()
    s.time_limit = 0.01
    ext.update_settings(s)
    assert np.isclose(ext.get_settings().time_limit, 0.01)
