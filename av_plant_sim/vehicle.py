"""The plant: nonlinear 6-state dynamic bicycle model with linear tyres (SPEC.md, thesis 3.4-3.5).

State x = [Vx, Vy, psi, psidot, X, Y], input u = [delta, a]. The plant integrates the continuous
model accurately (classical RK4 with substeps, zero-order-hold input); it never uses the
controller's Euler discretisation. The model is singular at Vx = 0: :class:`Plant` refuses to
integrate below ``vx_min_domain`` (default 0.5 m/s) and raises :class:`PlantDomainError`.
"""
from __future__ import annotations

import math

import numpy as np

from lpv_mpc_av.params import VehicleParams
from lpv_mpc_controller import model


class PlantDomainError(RuntimeError):
    """The state left the model's domain (Vx too small, or non-finite)."""


def rhs(x, u, p: VehicleParams) -> tuple:
    """Continuous dynamics f(x, u) of SPEC.md (:func:`lpv_mpc_controller.model.rhs`), as plain floats."""
    return model.rhs(float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(u[0]), float(u[1]),
                     model.params_tuple(p))


def rk4_step(x, u, dt: float, p: VehicleParams, substeps: int = 1) -> tuple:
    """Integrate ``substeps`` classical RK4 steps of size dt/substeps with u held (ZOH).

    :func:`lpv_mpc_controller.model.rk4`, compiled where numba is present (the closed loop calls
    it 2,800 times per U-shape run)."""
    return model.rk4(float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]), float(x[5]),
                     float(u[0]), float(u[1]), float(dt), int(substeps), model.params_tuple(p))


class Plant:
    """The simulated vehicle: holds the state and advances it by one control period at a time."""

    def __init__(self, vehicle: VehicleParams, x0, *, substeps: int = 4, vx_min_domain: float = 0.5):
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.vehicle = vehicle
        self.substeps = int(substeps)
        self.vx_min_domain = float(vx_min_domain)
        self.x = tuple(float(v) for v in x0)
        self._check(self.x)

    def _check(self, x):
        if not all(math.isfinite(v) for v in x):
            raise PlantDomainError(f"plant state is not finite: {x}")
        if x[0] < self.vx_min_domain:
            raise PlantDomainError(
                f"Vx = {x[0]:.3f} m/s is below {self.vx_min_domain} m/s: the bicycle model is singular at Vx = 0")

    def step(self, u, dt: float) -> np.ndarray:
        """Advance by ``dt`` seconds with the command ``u`` = (delta, a) held; returns the new state."""
        if not (math.isfinite(u[0]) and math.isfinite(u[1])):
            raise ValueError(f"plant input is not finite: {tuple(u)}")
        x = rk4_step(self.x, u, dt, self.vehicle, self.substeps)
        self._check(x)
        self.x = x
        return np.array(x)

    @property
    def state(self) -> np.ndarray:
        return np.array(self.x)
