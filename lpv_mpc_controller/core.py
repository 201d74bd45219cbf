"""The controller as both worlds run it: input checks, heading continuity, horizon reference,
MPC step and a safe command when the inputs cannot be trusted. No ROS imports.

The ROS node converts messages into (stamp, state, waypoints) and calls :meth:`ControllerCore.compute`;
the offline closed loop calls the same method with the same numbers.

Safe command (documented fallback when the state or reference is unusable): keep the previous
steering angle and move the acceleration command toward ``safe_decel`` (default -1 m/s^2) at the
Delta-a rate limit; the command is always finite and inside the hard input limits.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lpv_mpc_av.msg_math import NS_PER_S
from lpv_mpc_av.params import ControllerConfig
from lpv_mpc_controller.delay import DelayCompensator
from lpv_mpc_controller.mpc import MPC, MPCResult
from lpv_mpc_controller.odometry import TwistCompletion
from reference_publisher.path_following import PathFollower
from reference_publisher.sampling import (EXTRAPOLATED, IN_PAST, STARTS_LATER, WaypointError,
                                          Waypoints, horizon_reference)

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


@dataclass
class Command:
    u: np.ndarray                 # (delta [rad], a [m/s^2]), always finite
    level: int = OK               # OK / WARN / ERROR
    message: str = "ok"
    result: MPCResult | None = None
    ref: np.ndarray | None = None  # horizon reference used (Np, 6)
    safe: bool = False            # True when the safe command replaced the MPC
    extra: dict = field(default_factory=dict)


class ControllerCore:
    def __init__(self, cfg: ControllerConfig, *, safe_decel: float = -1.0, u0=None):
        self.cfg = cfg
        self.mpc = MPC(cfg)
        self.paths = PathFollower(cfg)  # untimed and infeasible timed paths (docs/paths.md)
        self.twist = TwistCompletion(cfg.odometry_twist, cfg.mpc.ts)  # kinematic odometry
        self.safe_decel = float(safe_decel)
        p = cfg.vehicle
        self.u_prev = np.array(u0 if u0 is not None else (0.0, p.mu * p.g), dtype=float)
        self.psi_cont = None
        self.last_stamp_ns = None
        self.safe_count = 0
        self.steps = 0
        # actuation delay: plan from the state predicted over the delay (lpv_mpc_controller/delay.py)
        self.delay = (DelayCompensator(cfg.mpc.actuation_delay, p, self.u_prev,
                                       vx_floor=cfg.constraints.vx_min * 0.5)
                      if cfg.mpc.actuation_delay > 0 else None)

    def set_weights(self, weights):
        self.mpc.set_weights(weights)

    def safe_command(self, reason: str, level: int = ERROR) -> Command:
        c = self.cfg.constraints
        delta = float(np.clip(self.u_prev[0], -c.delta_max, c.delta_max))
        a_prev = float(self.u_prev[1]) if math.isfinite(self.u_prev[1]) else 0.0
        a = a_prev + float(np.clip(self.safe_decel - a_prev, -c.daccel_max, c.daccel_max))
        self.u_prev = np.array([delta, a])
        self.safe_count += 1
        self.mpc.reset()
        return Command(u=self.u_prev.copy(), level=level, message=reason, safe=True)

    def compute(self, t_ns: int, x_meas, waypoints: Waypoints | None) -> Command:
        """One control step at time ``t_ns`` (the state's stamp) from the measured state
        [Vx, Vy, psi, psidot, X, Y] and the reference waypoints."""
        cmd = self._compute(t_ns, x_meas, waypoints)
        if self.delay is not None and (self.last_stamp_ns is None or int(t_ns) >= self.last_stamp_ns):
            self.delay.record(t_ns, cmd.u)  # what the actuator will apply from t + delay
        return cmd

    def _compute(self, t_ns: int, x_meas, waypoints: Waypoints | None) -> Command:
        x = np.asarray(x_meas, dtype=float)
        if x.shape != (6,) or not math.isfinite(x.sum()):
            return self.safe_command(f"state is not finite or malformed: {np.array2string(x, precision=3)}")
        if self.last_stamp_ns is not None and t_ns <= self.last_stamp_ns:
            return self.safe_command(
                f"state stamp {t_ns / NS_PER_S:.3f} s is not after the previous {self.last_stamp_ns / NS_PER_S:.3f} s",
                level=WARN)
        if waypoints is None:
            return self.safe_command("no reference path received yet", level=WARN)
        try:
            waypoints.validate()
        except WaypointError as exc:
            return self.safe_command(f"reference path rejected: {exc}")
        if x[0] < self.cfg.constraints.vx_min * 0.5:
            return self.safe_command(f"Vx = {x[0]:.2f} m/s is outside the model's domain (Vx >= "
                                     f"{self.cfg.constraints.vx_min * 0.5:.2f} m/s)")
        x = self.twist.complete(t_ns, x, self.last_stamp_ns, self.mpc.prev_x_pred)
        psi = float(x[2])
        if self.psi_cont is not None:
            psi = self.psi_cont + (psi - self.psi_cont + math.pi) % (2 * math.pi) - math.pi
        s = self.cfg.mpc
        t_plan = t_ns
        x = x.copy()
        x[2] = psi
        if self.delay is not None:
            # the command decided now acts from t + delay: plan from the state predicted there
            x = self.delay.predict(t_ns, x)
            t_plan = int(t_ns) + self.delay.delay_ns
        try:
            if self.paths.handles(waypoints):  # untimed / infeasible timed: planned from the geometry
                ref, flag, note = self.paths.horizon_reference(waypoints, x, x[2])
            else:
                (ref, flag), note = horizon_reference(waypoints, t_plan, s.ts_ns, s.horizon, x[2]), ""
        except WaypointError as exc:
            return self.safe_command(f"reference path rejected: {exc}")
        if flag & IN_PAST:
            return self.safe_command("reference path lies entirely in the past")
        level, message = OK, "ok"
        if flag & (EXTRAPOLATED | STARTS_LATER):
            level, message = WARN, ("reference path does not cover the horizon: extended along its last segment"
                                    if flag & EXTRAPOLATED else "reference path starts after the current time")
        if note:
            level, message = WARN, note
        if self.delay is not None and not self.delay.last_ok:
            level, message = WARN, "delay prediction left the model's domain: planned from the measured state"
        if self.cfg.formulation == "lti" and self.mpc.operating_point is None:
            p = self.cfg.vehicle
            self.mpc.set_operating_point([ref[0, 0], 0.0, ref[0, 2], 0.0, ref[0, 4], ref[0, 5]],
                                         [0.0, p.mu * p.g])
        res = self.mpc.step(x, self.u_prev, ref)
        if not res.solved:
            level, message = WARN, f"QP failed ({res.status}); applied the shifted previous plan"
        self.psi_cont = psi
        self.last_stamp_ns = int(t_ns)
        self.u_prev = res.u.copy()
        self.steps += 1
        return Command(u=res.u.copy(), level=level, message=message, result=res, ref=ref,
                       extra={"coverage": flag})
