"""Plants beyond the controller's own model, behind one interface (:class:`vehicle.PlantBase`).

:func:`make_plant` builds the plant a :class:`av_foundation.params.PlantConfig` names:

- ``linear``: the controller's own model (:class:`vehicle.Plant`, compiled RK4); with a servo it
  becomes :class:`BicyclePlant` (the same equations, one more state);
- ``pacejka``: :class:`BicyclePlant` with magic-formula lateral tyres
  Fy = D sin(C atan(B alpha - E (B alpha - atan(B alpha)))), D = friction * static axle load,
  B = cornering stiffness / (C D) unless given: small slip angles give the linear plant's forces
  exactly, the tyres saturate at D. Same slip angles (alpha_f = delta - (Vy + lf r) / Vx,
  alpha_r = -(Vy - lr r) / Vx) and rigid-body equations (:func:`av_foundation.model.body`)
  as the linear model, so the two differ only in their tyres;
- ``cr-st``, ``cr-std``, ``cr-mb``: :class:`CommonRoadPlant`, the CommonRoad single-track,
  single-track drift and multi-body models of PyPI ``commonroad-vehicle-models`` (called, not
  re-implemented) with parameter set 1 (Ford Escort), 2 (BMW 320i) or 3 (VW Vanagon).

Every plant integrates its own continuous state with classical RK4 (substeps, zero-order-hold
command). Options, for any plant:

- **steering servo** (``servo_tau`` > 0): the steering angle is a state driven by the command
  through a first-order lag with rate limit, delta' = clip((delta_cmd - delta) / tau, -rate, rate),
  integrated together with the vehicle (not step-wise), so it is exact up to RK4's accuracy.
  The CommonRoad models take the steering *velocity* as input: this servo is how our steering
  angle command drives them (their own steering-velocity limits apply on top, inside the
  library);
- **parameter scaling** (``mass_scale``, ``inertia_scale``, ``cornering_scale``, and ``friction`` on
  cr-std / cr-mb): the plant's own vehicle is changed, never the controller's model (robustness
  tests, ``lpv-mpc tune --plants``). Bicycles: m, Iz, Cf and Cr of the vehicle are multiplied
  (pacejka's D = friction m g l / L follows the mass, its B the stiffness). CommonRoad: a copy of
  the set's parameters gets m, I_z, the tyres' p_ky1 (cornering stiffness per unit load) and p_dx1,
  p_dy1 (friction) multiplied; their tyre forces scale with the axle load, so a heavier ST car keeps
  its lateral acceleration per slip angle and only its load-to-inertia ratio changes. ST's tyres are
  linear (mu C_S = -p_ky1: friction cancels) and the MB's masses are coupled: friction on linear /
  cr-st and mass or inertia on cr-mb are refused by :class:`PlantConfig`;
- **actuation delay** (``delay`` > 0): :class:`DelayedPlant`, a FIFO of time-stamped commands
  around the plant; a command given at t acts from t + delay on, whatever dt is (the step is
  split at the switching instants, in integer nanoseconds). Before the first delayed command is
  due, the first command is held.
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from av_plant_sim.vehicle import Plant, PlantBase, PlantDomainError
from av_foundation.params import COMMONROAD_MODELS, COMMONROAD_SETS, ParameterError, PlantConfig, VehicleParams
from av_foundation import model

__all__ = ["make_plant", "BicyclePlant", "CommonRoadPlant", "DelayedPlant", "OdePlant", "PlantDomainError",
           "commonroad_parameters", "equivalent_vehicle", "default_substeps", "scaled_vehicle"]

NS_PER_S = 1_000_000_000
# the ODE plants' ``substeps`` count per this much simulated time: a 0.05 s control period gets
# ``substeps`` RK4 steps, a 5 ms real-time integration step proportionally fewer (at least one)
SUBSTEP_SPAN = 0.05
# RK4 substeps per 0.05 s step when the configuration says 0 (measured against 64 substeps over
# 10 s of tracking-like inputs: ST 1e-5 m, STD 3e-5 m, MB 1e-3 m; STD and MB are stiff: their
# wheel-speed and tyre dynamics need h <= 3 ms, with 8 substeps STD is 0.4-1 m off)
COMMONROAD_SUBSTEPS = {"cr-st": 8, "cr-std": 16, "cr-mb": 16}


def default_substeps(cfg: PlantConfig, caller: int = 4) -> int:
    return cfg.substeps or COMMONROAD_SUBSTEPS.get(cfg.model, caller)


class OdePlant(PlantBase):
    """A plant given by a native continuous state z and its right-hand side, integrated with RK4
    steps of at most SUBSTEP_SPAN / substeps (0.05 s / substeps), with an optional steering servo; subclasses define ``_f(z, delta, steer_rate, a)``, ``_to_ours(z)`` and
    ``_from_ours(x)``. With a servo, z[``steer_index``] is the steering angle and ``_f`` gets
    the servo's steering rate; without, ``_f`` gets the commanded angle."""
    steer_index: int | None = None

    def __init__(self, x0, *, substeps: int, servo_tau: float = 0.0, servo_rate: float = 0.0,
                 vx_min_domain: float = 0.5, initial_steering: float = 0.0):
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.substeps = int(substeps)
        self.servo_tau = float(servo_tau)
        self.servo_rate = float(servo_rate) if servo_rate > 0 else math.inf
        self.vx_min_domain = float(vx_min_domain)
        self.initial_steering = float(initial_steering)
        self.reset(x0)

    # -- servo
    def servo_rate_of(self, delta_cmd: float, delta: float) -> float:
        """delta' of the first-order servo with rate limit."""
        r = (delta_cmd - delta) / self.servo_tau
        lim = self.servo_rate
        return lim if r > lim else (-lim if r < -lim else r)

    def _deriv(self, z, delta_cmd, a):
        if self.steer_index is None:
            return self._f(z, delta_cmd, 0.0, a)
        return self._f(z, z[self.steer_index], self.servo_rate_of(delta_cmd, z[self.steer_index]), a)

    # -- interface
    def reset(self, x0) -> None:
        x = tuple(float(v) for v in x0)
        if len(x) != 6:
            raise ValueError(f"a state has 6 entries [Vx, Vy, psi, psidot, X, Y], got {len(x)}")
        self._check(x)
        self.z = list(self._from_ours(x))
        self.x = tuple(self._to_ours(self.z))

    def step(self, u, dt: float) -> np.ndarray:
        self._check_input(u)
        d, a = float(u[0]), float(u[1])
        dt = float(dt)
        n_steps = max(1, math.ceil(dt * self.substeps / SUBSTEP_SPAN - 1e-9))  # h <= SUBSTEP_SPAN / substeps
        h = dt / n_steps
        h2, h6 = 0.5 * h, h / 6.0
        z = self.z
        n = len(z)
        f = self._deriv
        try:
            for _ in range(n_steps):
                k1 = f(list(z), d, a)
                k2 = f([z[i] + h2 * k1[i] for i in range(n)], d, a)
                k3 = f([z[i] + h2 * k2[i] for i in range(n)], d, a)
                k4 = f([z[i] + h * k3[i] for i in range(n)], d, a)
                z = [z[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(n)]
        except (ArithmeticError, ValueError) as exc:  # e.g. a wheel speed at 0 in the library's slip
            raise PlantDomainError(f"{self.name}: the integration failed ({type(exc).__name__}: {exc}); "
                                   f"more substeps may help") from None
        self._post_step(z)
        x = tuple(self._to_ours(z))
        self._check(x)
        self.z, self.x = z, x
        return np.array(x)

    def _post_step(self, z):
        """Projection after a step (e.g. wheel speeds kept non-negative); default none."""

    @property
    def steering(self) -> float:
        """The actual steering angle (with a servo: its state; without: nan)."""
        return self.z[self.steer_index] if self.steer_index is not None else math.nan


class BicyclePlant(OdePlant):
    """The bicycle with linear (``tyres='linear'``) or Pacejka tyres; z = our state [+ delta]."""

    def __init__(self, vehicle: VehicleParams, x0, *, tyres: str = "linear", friction: float = 1.0,
                 c: float = 1.9, e: float = 0.97, b_front: float = 0.0, b_rear: float = 0.0, **kw):
        self.vehicle = vehicle
        self._P = model.params_tuple(vehicle)
        self.tyres = tyres
        self.name = tyres
        if tyres == "pacejka":
            p = vehicle
            wb = p.lf + p.lr
            self.d_front = friction * p.mass * p.g * p.lr / wb  # static axle loads
            self.d_rear = friction * p.mass * p.g * p.lf / wb
            self.c, self.e = float(c), float(e)
            self.b_front = b_front or p.cornering_front / (c * self.d_front)
            self.b_rear = b_rear or p.cornering_rear / (c * self.d_rear)
        elif tyres != "linear":
            raise ValueError(f"tyres must be 'linear' or 'pacejka', got {tyres!r}")
        self.steer_index = 6 if kw.get("servo_tau", 0.0) > 0 else None
        super().__init__(x0, **kw)

    def pacejka(self, alpha: float, b: float, d: float) -> float:
        """Magic formula D sin(C atan(B alpha - E (B alpha - atan(B alpha))))."""
        ba = b * alpha
        return d * math.sin(self.c * math.atan(ba - self.e * (ba - math.atan(ba))))

    def tyre_forces(self, vx, vy, r, delta):
        """Pacejka tyre forces (the linear tyres are the model's own: :func:`av_foundation.model.rhs`)."""
        p = self.vehicle
        return (self.pacejka(delta - (vy + p.lf * r) / vx, self.b_front, self.d_front),
                self.pacejka(-(vy - p.lr * r) / vx, self.b_rear, self.d_rear))

    def _f(self, z, delta, steer_rate, a):
        vx, vy, psi, r = z[0], z[1], z[2], z[3]
        if self.tyres == "linear":
            f = model.rhs(vx, vy, psi, r, delta, a, self._P)
        else:
            fyf, fyr = self.tyre_forces(vx, vy, r, delta)
            f = model.body(vx, vy, psi, r, delta, a, fyf, fyr, self._P)
        return (*f, steer_rate) if self.steer_index is not None else f

    def _to_ours(self, z):
        return z[:6]

    def _from_ours(self, x):
        return list(x) + ([self.initial_steering] if self.steer_index is not None else [])


def commonroad_parameters(vehicle_set: int, cfg: PlantConfig | None = None):
    """The CommonRoad library's parameter object of set 1, 2 or 3 (a fresh object), with the
    scaling of ``cfg`` (mass, inertia, cornering stiffness, friction) applied."""
    try:
        from vehiclemodels.vehicle_parameters import setup_vehicle_parameters
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise ParameterError(f"the CommonRoad plants need PyPI package commonroad-vehicle-models: {exc}") from None
    if vehicle_set not in COMMONROAD_SETS:
        raise ParameterError(f"vehicle_set {vehicle_set} is not one of {sorted(COMMONROAD_SETS)}")
    p = setup_vehicle_parameters(vehicle_id=int(vehicle_set))
    if cfg is not None:
        p.m *= cfg.mass_scale
        p.I_z *= cfg.inertia_scale
        p.tire.p_ky1 *= cfg.cornering_scale
        p.tire.p_dx1 *= cfg.friction
        p.tire.p_dy1 *= cfg.friction
    return p


def scaled_vehicle(cfg: PlantConfig, vehicle: VehicleParams) -> VehicleParams:
    """The bicycle plants' vehicle with ``cfg``'s mass, inertia and cornering-stiffness scaling."""
    if not cfg.scaled:
        return vehicle
    return dataclasses.replace(vehicle, mass=vehicle.mass * cfg.mass_scale,
                               inertia_z=vehicle.inertia_z * cfg.inertia_scale,
                               cornering_front=vehicle.cornering_front * cfg.cornering_scale,
                               cornering_rear=vehicle.cornering_rear * cfg.cornering_scale)


def equivalent_vehicle(cfg: PlantConfig, vehicle: VehicleParams) -> VehicleParams:
    """The controller-model parameters (linear-tyre bicycle) that match the plant best.

    ``linear`` and ``pacejka``: ``vehicle`` itself (Pacejka's B is derived from its stiffness).
    CommonRoad: mass, yaw inertia, lf = a, lr = b of the set, and the cornering stiffness the ST
    model uses at zero acceleration, C_f = -p_ky1 m g lr / (lf + lr), C_r = -p_ky1 m g lf / (lf + lr)
    (ST: mu C_S = -p_ky1 per unit axle load), no rolling resistance (mu = 0: the CommonRoad models
    take the longitudinal acceleration directly). The plant's scaling (``mass_scale``, ...) is
    included: these are the parameters of the plant as it is driven."""
    if cfg.model not in COMMONROAD_MODELS:
        return scaled_vehicle(cfg, vehicle)
    p = commonroad_parameters(cfg.vehicle_set, cfg)
    wb = p.a + p.b
    ky = -p.tire.p_ky1
    return VehicleParams(mass=float(p.m), inertia_z=float(p.I_z), cornering_front=ky * p.m * 9.81 * p.b / wb,
                         cornering_rear=ky * p.m * 9.81 * p.a / wb, lf=float(p.a), lr=float(p.b), mu=0.0, g=9.81)


class CommonRoadPlant(OdePlant):
    """A CommonRoad vehicle model (``st``, ``std`` or ``mb``) through the library, steering servo on.

    State mapping, exact at the reference point of all three models, the (sprung mass's) centre
    of gravity that a and b are measured from: ST and STD have v (speed of the CG) and beta (slip
    angle at the CG), so Vx = v cos(beta), Vy = v sin(beta); MB has the body-frame velocities
    Vx = x4, Vy = x11 (1-based) directly. psi, psidot, X, Y are states of all three. The inverse
    (v = hypot(Vx, Vy), beta = atan2(Vy, Vx)) builds the initial state with the library's
    init_std / init_mb (wheel speeds, suspension at rest) and steering angle ``initial_steering``.
    """

    def __init__(self, kind: str, vehicle_set: int, x0, *, config: PlantConfig | None = None, **kw):
        if kind not in ("st", "std", "mb"):
            raise ValueError(f"CommonRoad model must be st, std or mb, got {kind!r}")
        if kw.get("servo_tau", 0.0) <= 0.0:
            raise ParameterError("the CommonRoad models need a steering servo (servo_tau > 0)")
        self.kind = kind
        self.name = f"cr-{kind}"
        self.vehicle_set = int(vehicle_set)
        self.p = commonroad_parameters(vehicle_set, config)
        if kind == "st":
            from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st as fn
            from vehiclemodels.init_st import init_st
            self._init = lambda s: init_st(s)
        elif kind == "std":
            from vehiclemodels.vehicle_dynamics_std import vehicle_dynamics_std as fn
            from vehiclemodels.init_std import init_std
            self._init = lambda s: init_std(s, self.p)
        else:
            from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb as fn
            from vehiclemodels.init_mb import init_mb
            self._init = lambda s: init_mb(s, self.p)
        self._fn = fn
        self.steer_index = 2
        super().__init__(x0, **kw)

    def _f(self, z, delta, steer_rate, a):
        return self._fn(z, [steer_rate, a], self.p)

    def _post_step(self, z):
        if self.kind == "std":  # the library clamps negative wheel speeds inside its rhs; keep the state so
            z[7], z[8] = max(0.0, z[7]), max(0.0, z[8])

    def _to_ours(self, z):
        if self.kind == "mb":
            vx, vy = z[3], z[10]
        else:
            v, beta = z[3], z[6]
            vx, vy = v * math.cos(beta), v * math.sin(beta)
        return (vx, vy, z[4], z[5], z[0], z[1])

    def _from_ours(self, x):
        vx, vy, psi, r, X, Y = x
        return [float(v) for v in self._init([X, Y, self.initial_steering, math.hypot(vx, vy), psi, r,
                                              math.atan2(vy, vx)])]


class DelayedPlant(PlantBase):
    """Actuation delay around any plant: a FIFO of (due time, command) in integer nanoseconds.

    ``step(u, dt)`` queues u as due at t + delay and integrates the inner plant piecewise over
    [t, t + dt], switching to each queued command exactly when it is due (the delay need not be
    a multiple of dt). Before the first command is due, the first command is held."""

    def __init__(self, inner: PlantBase, delay: float):
        if not (delay >= 0.0 and math.isfinite(delay)):
            raise ValueError(f"delay must be a finite number >= 0, got {delay!r}")
        self.inner = inner
        self.delay_ns = int(round(delay * NS_PER_S))
        self.name = inner.name
        self.vx_min_domain = inner.vx_min_domain
        self._reset_queue()

    def _reset_queue(self):
        self.t_ns = 0
        self.queue = collections.deque()
        self.applied = None   # the command acting now

    def reset(self, x0) -> None:
        self.inner.reset(x0)
        self._reset_queue()

    @property
    def x(self):
        return self.inner.x

    def step(self, u, dt: float) -> np.ndarray:
        self._check_input(u)
        u = (float(u[0]), float(u[1]))
        dt_ns = int(round(float(dt) * NS_PER_S))
        if dt_ns <= 0:
            raise ValueError(f"dt must be at least 1 ns, got {dt!r}")
        self.queue.append((self.t_ns + self.delay_ns, u))
        if self.applied is None:
            self.applied = u
        t, t_end = self.t_ns, self.t_ns + dt_ns
        while t < t_end:
            while self.queue and self.queue[0][0] <= t:
                self.applied = self.queue.popleft()[1]
            t_next = min(t_end, self.queue[0][0]) if self.queue else t_end
            if t_next == t_end and t == self.t_ns:
                self.inner.step(self.applied, dt)   # a whole step: the plant's own dt, unchanged
            else:
                self.inner.step(self.applied, (t_next - t) / NS_PER_S)
            t = t_next
        self.t_ns = t_end
        return self.inner.state


def make_plant(cfg: PlantConfig | None, vehicle: VehicleParams, x0, *, substeps: int = 4,
               vx_min_domain: float = 0.5) -> PlantBase:
    """The plant ``cfg`` names (None: the linear plant), at our state x0. ``vehicle``: the bicycle's
    parameters (linear, pacejka); ``substeps``: the caller's RK4 substeps, used when ``cfg.substeps``
    is 0 for the bicycles (the CommonRoad models have their own defaults, :data:`COMMONROAD_SUBSTEPS`)."""
    cfg = cfg or PlantConfig()
    n = default_substeps(cfg, substeps)
    vehicle = scaled_vehicle(cfg, vehicle)
    servo = dict(servo_tau=cfg.servo_tau, servo_rate=cfg.servo_rate, initial_steering=cfg.initial_steering)
    if cfg.model == "linear" and not cfg.servo:
        plant = Plant(vehicle, x0, substeps=n, vx_min_domain=vx_min_domain)
    elif cfg.model in ("linear", "pacejka"):
        plant = BicyclePlant(vehicle, x0, tyres=cfg.model, friction=cfg.friction, c=cfg.pacejka_c,
                             e=cfg.pacejka_e, b_front=cfg.pacejka_b_front, b_rear=cfg.pacejka_b_rear,
                             substeps=n, vx_min_domain=vx_min_domain, **servo)
    else:
        plant = CommonRoadPlant(cfg.model[3:], cfg.vehicle_set, x0, config=cfg, substeps=n,
                                vx_min_domain=vx_min_domain, **servo)
    return DelayedPlant(plant, cfg.delay) if cfg.delay > 0 else plant
