"""The plant: nonlinear 6-state dynamic bicycle model with linear tyres (thesis 3.4-3.5; docs/model.md).

State x = [Vx, Vy, psi, psidot, X, Y], input u = [delta, a]. The plant integrates the continuous
model accurately (classical RK4 with substeps, zero-order-hold input); it never uses the
controller's Euler discretisation. The model is singular at Vx = 0: :class:`Plant` refuses to
integrate below ``vx_min_domain`` (default 0.5 m/s) and raises :class:`PlantDomainError`.

:class:`PlantBase` is the interface of every plant; the other plants (Pacejka tyres, the
CommonRoad models, servo and delay) are in :mod:`av_plant_sim.plants`.
"""
from __future__ import annotations

import math

import numpy as np

from av_foundation import model
from av_foundation.params import VehicleParams

DEFAULT_SUBSTEPS = 4  # RK4 substeps per integration step of the bicycle plants


class PlantDomainError(RuntimeError):
    """The state left the model's domain (Vx too small, or non-finite)."""


class PlantBase:
    """The plant interface every simulated vehicle implements (used by ``lpv_mpc_av.sim``, the
    plant node and PSO through :func:`av_plant_sim.plants.make_plant`):

    - ``x``: the state as our tuple (Vx, Vy, psi, psidot, X, Y) at the centre of gravity: body
      velocities, yaw, yaw rate, position in the map frame. This is what goes into
      nav_msgs/Odometry (``ros_conv.state_msg``: pose = (X, Y, psi), twist in the body frame =
      (Vx, Vy, psidot)); ``state`` is the same as an array;
    - ``step(u, dt)``: advance ``dt`` seconds with the command u = (delta [rad], a [m/s^2]) held;
      returns the new ``state``; raises :class:`PlantDomainError` when the state leaves the
      closed loop's domain (Vx below ``vx_min_domain``, non-finite) and ValueError for a
      non-finite command;
    - ``reset(x0)``: start again from our state x0 (inner states, servo, delay line included).
    """
    name = "plant"
    vx_min_domain = 0.5
    x: tuple = ()

    def reset(self, x0) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def step(self, u, dt: float) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    @property
    def state(self) -> np.ndarray:
        return np.array(self.x)

    def _check(self, x):
        if not all(math.isfinite(v) for v in x):
            raise PlantDomainError(f"plant state is not finite: {x}")
        if x[0] < self.vx_min_domain:
            raise PlantDomainError(
                f"Vx = {x[0]:.3f} m/s is below {self.vx_min_domain} m/s: the bicycle model is singular at Vx = 0")

    @staticmethod
    def _check_input(u):
        if not (math.isfinite(u[0]) and math.isfinite(u[1])):
            raise ValueError(f"plant input is not finite: {tuple(u)}")


class Plant(PlantBase):
    """The controller's own model as the plant: the linear-tyre bicycle, compiled RK4
    (:func:`av_foundation.model.rk4`); holds the state and advances it one period at a time."""
    name = "linear"

    def __init__(self, vehicle: VehicleParams, x0, *, substeps: int = 4, vx_min_domain: float = 0.5):
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.vehicle = vehicle
        self._P = model.params_tuple(vehicle)
        self.substeps = int(substeps)
        self.vx_min_domain = float(vx_min_domain)
        self.reset(x0)

    def reset(self, x0) -> None:
        x = tuple(float(v) for v in x0)
        if len(x) != 6:
            raise ValueError(f"a state has 6 entries [Vx, Vy, psi, psidot, X, Y], got {len(x)}")
        self._check(x)
        self.x = x

    def step(self, u, dt: float) -> np.ndarray:
        """Advance by ``dt`` seconds with the command ``u`` = (delta, a) held; returns the new state."""
        self._check_input(u)
        x = self.x
        x = model.rk4(x[0], x[1], x[2], x[3], x[4], x[5], float(u[0]), float(u[1]), float(dt), self.substeps,
                      self._P)
        self._check(x)
        self.x = x
        return np.array(x)
