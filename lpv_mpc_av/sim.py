"""The ROS-free closed loop: reference -> controller -> plant -> state -> controller.

It calls the same core objects with the same numbers as the three ROS nodes in lock-step: the
reference sampled into time-stamped waypoints (:func:`sample_waypoints`), the state as read back
from nav_msgs/Odometry (:func:`measure_state`), :class:`ControllerCore` and the plant
(:func:`av_plant_sim.plants.make_plant`: the linear-tyre bicycle's RK4 by default, or any plant a
:class:`PlantConfig` names, or a plant object of the caller's with the
:class:`av_plant_sim.vehicle.PlantBase` interface).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from av_plant_sim.vehicle import DEFAULT_SUBSTEPS, PlantBase, PlantDomainError
from lpv_mpc_av import metrics as M
from av_foundation.msg_math import NS_PER_S, measure_state
from av_foundation.params import ControllerConfig, PlantConfig, VehicleParams
from lpv_mpc_controller.core import REFUSED, ControllerCore
from lpv_mpc_controller.horizon import horizon_span_ns
from lpv_mpc_controller.mpc import STATUS_CLASSES
from reference_publisher.sampling import sample_waypoints

# SimResult.status codes: the MPC's status classes, then a refused input (the safe command)
STEP_CLASSES = STATUS_CLASSES + (REFUSED,)
_CLASS_CODE = {c: i for i, c in enumerate(STEP_CLASSES)}


@dataclass
class SimResult:
    t: np.ndarray            # (K+1,)
    states: np.ndarray       # (K+1, 6) true plant states
    inputs: np.ndarray       # (K, 2) applied commands
    step_s: np.ndarray       # (K,) controller step time
    qp_solve_s: np.ndarray   # (K,) OSQP solve time
    qp_iter: np.ndarray      # (K,)
    solved: np.ndarray       # (K,) bool
    levels: np.ndarray       # (K,) diagnostic level
    slack: np.ndarray        # (K, 3)
    reference: object
    cfg: ControllerConfig
    aborted: str = ""        # why the run stopped early ("" = ran to the end)
    metrics: dict = field(default_factory=dict)
    status: np.ndarray | None = None  # (K,) index into STEP_CLASSES: solved, inaccurate, budget, fallback, refused

    def class_counts(self) -> dict:
        """Steps per class: qp_solved, qp_inaccurate, qp_budget, qp_fallback, refused."""
        st = np.zeros(0, dtype=int) if self.status is None else self.status
        n = np.bincount(st, minlength=len(STEP_CLASSES))
        return {(c if c == REFUSED else "qp_" + c): int(n[i]) for i, c in enumerate(STEP_CLASSES)}

    @property
    def qp_failures(self) -> int:
        return int(np.sum(~self.solved))


def reference_waypoints(reference, duration: float, ts_ns: int, horizon: int, settings=None):
    """All waypoints a reference node would stream over a run: spacing Ts, past the horizon's end.
    With the controller's MPCSettings ``settings`` they reach as far as the covers rule the nodes
    use asks of the last step (:func:`lpv_mpc_controller.horizon.covers`: the horizon plus the
    actuation delay), and never fewer than ``horizon + 3`` past it."""
    steps = int(round(duration * NS_PER_S / ts_ns))
    past = horizon + 3
    if settings is not None:
        past = max(past, -(-horizon_span_ns(settings) // ts_ns) + 2)
    return sample_waypoints(reference, 0, steps + past, ts_ns), steps


def simulate(reference, cfg: ControllerConfig, *, duration: float | None = None,
             plant_vehicle: VehicleParams | None = None, substeps: int = DEFAULT_SUBSTEPS, x0=None,
             abort_error_m: float = 100.0, progress=None, compute_metrics: bool = True,
             plant: PlantConfig | PlantBase | None = None, realtime: bool = False) -> SimResult:
    """Run the closed loop for ``duration`` seconds (default: the scenario's).

    ``plant``: which plant (default: the linear-tyre bicycle, the controller's own model): a
    PlantConfig (made by :func:`av_plant_sim.plants.make_plant`), or a plant object of your own
    with the :class:`av_plant_sim.vehicle.PlantBase` interface (``reset(x0)``, ``step(u, dt)``
    returning the new state, ``x``/``state``; raising PlantDomainError ends the run as failed):
    it is reset to ``x0`` and stepped as is (``substeps`` and ``plant_vehicle`` do not apply; the
    metrics' ``plant`` is its ``name``);
    ``plant_vehicle``: the bicycle plants' parameters (default: the controller's).
    ``realtime``: the controller enforces its wall-clock time budget as the real-time node does
    (results then depend on the machine's load when the budget binds).
    An untimed path (references.UntimedPath) goes to the controller untimed (its speed planned by
    the controller, with the path's explicit target speed, if any, as ``target_speed``)."""
    from av_plant_sim.plants import make_plant
    if getattr(reference, "untimed", False):
        if reference.target_speed is not None:
            cfg = cfg.replace(path=dataclasses.replace(cfg.path, target_speed=reference.target_speed))
        reference = reference.planned(cfg)
    duration = float(reference.sim_time if duration is None else duration)
    ts_ns = cfg.mpc.ts_ns
    ts = ts_ns / NS_PER_S
    if getattr(reference, "untimed", False):
        wp, steps = reference.untimed_waypoints(), int(round(duration * NS_PER_S / ts_ns))
    else:
        wp, steps = reference_waypoints(reference, duration, ts_ns, cfg.mpc.horizon, cfg.mpc)
    x0 = reference.initial_state() if x0 is None else np.asarray(x0, dtype=float)
    if plant is None or isinstance(plant, PlantConfig):
        plant_cfg = plant or PlantConfig()
        plant_label = plant_cfg.label()
        plant = make_plant(plant_cfg, plant_vehicle or cfg.vehicle, x0, substeps=substeps)
    else:  # the caller's own plant object
        plant_label = str(getattr(plant, "name", type(plant).__name__))
        plant.reset(x0)
    core = ControllerCore(cfg, realtime=True) if realtime else ControllerCore(cfg)
    states = np.empty((steps + 1, 6))
    states[0] = plant.state
    inputs = np.zeros((steps, 2))
    step_s = np.zeros(steps)
    qp_s = np.zeros(steps)
    qp_it = np.zeros(steps, dtype=int)
    solved = np.ones(steps, dtype=bool)
    levels = np.zeros(steps, dtype=int)
    slack = np.zeros((steps, 3))
    status = np.zeros(steps, dtype=int)
    aborted = ""
    k_done = 0
    for k in range(steps):
        t_ns = k * ts_ns
        cmd = core.compute(t_ns, measure_state(plant.x), wp)
        inputs[k] = cmd.u
        levels[k] = cmd.level
        status[k] = _CLASS_CODE[cmd.status_class]
        if cmd.result is not None:
            r = cmd.result
            step_s[k], qp_s[k], qp_it[k], solved[k] = r.step_s, r.qp_solve_s, r.qp_iterations, r.solved
            slack[k] = r.slack
        else:
            solved[k] = False
        try:
            states[k + 1] = plant.step(cmd.u, ts)
        except PlantDomainError as exc:
            aborted = f"plant left its domain at t = {(k + 1) * ts:.2f} s: {exc}"
            k_done = k
            break
        k_done = k + 1
        if progress is not None:
            progress(k + 1, steps)
        if abort_error_m and k % 20 == 0:
            ref_xy = reference.sample([(k + 1) * ts])
            if math.hypot(states[k + 1, 4] - ref_xy.x[0], states[k + 1, 5] - ref_xy.y[0]) > abort_error_m:
                aborted = f"diverged: more than {abort_error_m} m from the reference at t = {(k + 1) * ts:.2f} s"
                break
    n = k_done
    res = SimResult(t=np.arange(n + 1) * ts, states=states[:n + 1], inputs=inputs[:n], step_s=step_s[:n],
                    qp_solve_s=qp_s[:n], qp_iter=qp_it[:n], solved=solved[:n], levels=levels[:n],
                    slack=slack[:n], reference=reference, cfg=cfg, aborted=aborted, status=status[:n])
    if compute_metrics and n > 0:
        res.metrics = M.evaluate(res.t, res.states, res.inputs, reference, cfg.constraints, cfg.vehicle,
                                 step_s=res.step_s, qp_failures=res.qp_failures)
        res.metrics.update(res.class_counts())
        res.metrics["aborted"] = aborted
        res.metrics["controller"] = cfg.formulation
        res.metrics["scenario"] = getattr(reference, "name", "path")
        res.metrics["plant"] = plant_label
    return res


def simulate_disturbed(reference, cfg: ControllerConfig, dist) -> np.ndarray:
    """The closed loop on the controller's own model plus a constant additive disturbance
    ``dist`` = (Vx', Vy', yaw rate') [m/s^2, m/s^2, rad/s^2], over the reference's sim_time; the
    plant step is the delay compensator's exact prediction of that model (no delay, no servo).
    Returns the states (steps + 1, 6), the initial state first. For offset-free checks
    (docs/robust.md, ``bench/offset_free.py``)."""
    from lpv_mpc_controller.delay import DelayCompensator
    wp, steps = reference_waypoints(reference, reference.sim_time, cfg.mpc.ts_ns, cfg.mpc.horizon)
    core = ControllerCore(cfg)
    x = reference.initial_state()
    d = DelayCompensator(0.0, cfg.vehicle, (0.0, 0.0))
    xs = [x]
    for k in range(steps):
        cmd = core.compute(k * cfg.mpc.ts_ns, x, wp)
        d.reset()
        d.record(k * cfg.mpc.ts_ns, cmd.u)
        x = d.predict_to(k * cfg.mpc.ts_ns, x, (k + 1) * cfg.mpc.ts_ns, dist)
        xs.append(x)
    return np.array(xs)
