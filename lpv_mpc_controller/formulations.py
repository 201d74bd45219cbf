"""The MPC formulations as objects: what each one's step model is and how the MPC runs it.

All formulations share one QP (:mod:`lpv_mpc_controller.qp_layout`); they differ in where the
model of each predicted step (Ad_i, Bd_i, c_i) comes from. :func:`formulation` turns the
configuration's string (``ControllerConfig.formulation``, one of params.CONTROLLERS) into one of
these objects, once, and the MPC reads only their properties:

- ``kernel_code``: the compiled step's model (kernels.MODEL_*), None when it has none (then the
  model is built by :meth:`Formulation.linearise` or the iteration and condensed on its own);
- ``schedules_lpv``: Ad, Bd from the thesis LPV factorisation on a scheduling trajectory (their
  constant entries are set once); ``heading``: with the heading sensitivity of the position rows;
- ``fixed_model``: one model for the whole run, set by ``MPC.set_operating_point`` before the
  first step;
- ``iterates``: re-linearise along the nonlinear predicted trajectory and re-solve until the
  input plan converges (a sequential QP on the nonlinear horizon problem).
"""
from __future__ import annotations

from lpv_mpc_controller import kernels


class Formulation:
    """A formulation's properties (see the module) and its model of one step."""
    name = ""
    kernel_code: int | None = None
    schedules_lpv = False
    heading = False
    fixed_model = False
    iterates = False

    def linearise(self, mpc, x0, u_prev) -> None:
        """Write this step's model (mpc.A, mpc.B, mpc.cvec) from the state and the last input."""

    def __repr__(self) -> str:
        return f"<formulation {self.name}>"


class Lpv(Formulation):
    """``lpv``: the thesis LPV form A(Vx, Vy, psi, delta), B(delta), scheduled on the previous
    step's prediction shifted by one step (first point: the current state), plus the heading
    sensitivity of the position rows at the scheduled point (d(X', Y')/d psi and its affine term)."""
    name, kernel_code, schedules_lpv, heading = "lpv", kernels.MODEL_LPV, True, True

    def linearise(self, mpc, x0, u_prev) -> None:
        mpc._lpv_model(x0, u_prev, heading=self.heading)


class LpvThesis(Lpv):
    """``lpv-thesis``: the thesis factorisation alone, c = 0. It holds psi only as a scheduling
    parameter, so its QP sees no effect of heading on position inside the horizon."""
    name, kernel_code, heading = "lpv-thesis", kernels.MODEL_LPV_THESIS, False


class Ltv(Formulation):
    """``ltv``: one Jacobian linearisation at the current state and last input, with affine term."""
    name, kernel_code = "ltv", kernels.MODEL_LTV

    def linearise(self, mpc, x0, u_prev) -> None:
        mpc._ltv_model(x0, u_prev)


class Lti(Formulation):
    """``lti``: one fixed linearisation for the whole run (the thesis's "Linear MPC")."""
    name, kernel_code, fixed_model = "lti", kernels.MODEL_LTI, True


class Nmpc(Formulation):
    """``nmpc``: re-linearise along the nonlinear predicted trajectory (Euler, RK4 or
    exponential-Euler steps of the nonlinear model per the discretisation) and re-solve until the
    input plan converges."""
    name, iterates = "nmpc", True


FORMULATIONS = {f.name: f for f in (Lpv(), LpvThesis(), Ltv(), Lti(), Nmpc())}


def formulation(name: str) -> Formulation:
    """The formulation of a configuration string (params.CONTROLLERS)."""
    try:
        return FORMULATIONS[name]
    except KeyError:
        raise ValueError(f"unknown formulation {name!r}: one of {', '.join(FORMULATIONS)}") from None
