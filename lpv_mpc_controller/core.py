"""The controller as both worlds run it: input checks, heading continuity, horizon reference,
MPC step and a safe command when the inputs cannot be trusted. No ROS imports.

The ROS node converts messages into (stamp, state, waypoints) and calls :meth:`ControllerCore.compute`;
the offline closed loop calls the same method with the same numbers.

Safe command (documented fallback when the state or reference is unusable): keep the previous
steering angle and move the acceleration command toward ``safe_decel`` (default -1 m/s^2) at the
Delta-a rate limit; the command is always finite and inside the hard input limits.

Refusal rules (ERROR and the safe command; the MPC never sees such a state): a state that is not
six finite numbers; one outside the state domain (|Vx| > domain_vx_max, Vx below half of vx_min,
|Vy| > domain_vy_max, |yaw rate| > domain_yaw_rate_max, |X| or |Y| > domain_position_max, |psi| >
1e6 rad); a reference path that is unusable (Waypoints.validate, coordinates beyond
domain_position_max) or asks for a speed or yaw rate outside the domain. Every refusal and every
failed QP resets the MPC (plan, scheduling, warm start, OSQP's duals and rho), so no single bad
input can change the steps after it beyond the safe command it was answered with.

Offset-free tracking (``disturbance_gain`` g > 0, docs/robust.md): an additive disturbance d on
the Vx' and yaw-rate' rows of the model (d = (Vx', Vy', yaw rate') with Vy' kept 0: see
DISTURBANCE_ROWS), estimated from the one-step prediction error. At each
step the previous accepted state (stamp t0) is predicted to this state's stamp t with the model
(commands as applied: delay, servo) plus d; the error e updates d <- d + g e / (t - t0) on those
rows (g = 1: dead-beat), clipped to DISTURBANCE_MAX. The elapsed time, not Ts, is used; a gap of
more than DISTURBANCE_MAX_GAP periods (or 1 s), or a prediction that leaves the model's domain,
skips the update. A safe command (refused input) resets d to zero. d enters the delay prediction
and every step of the MPC's horizon (its affine term).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from av_foundation.layout import STATE_NAMES
from av_foundation.msg_math import NS_PER_S
from av_foundation.params import ControllerConfig
from lpv_mpc_controller.delay import DelayCompensator
from lpv_mpc_controller.mpc import MPC, MPCResult
from lpv_mpc_controller.odometry import TwistCompletion
from lpv_mpc_controller.path_following import PathFollower
from av_foundation.waypoints import EXTRAPOLATED, IN_PAST, STARTS_LATER, TIMED, WaypointError, Waypoints
from lpv_mpc_controller.horizon import horizon_reference, speed_and_yaw_rate_max

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels
PSI_MAX = 1e6  # |psi| [rad] beyond which a heading has lost its precision (1e6 rad: 160,000 turns)
REFUSED = "refused"  # Command.counts key of safe commands (refused inputs)
# the rows whose disturbance is estimated: Vx' and yaw rate'. Vy' is not: a lateral-velocity
# disturbance made the loop unstable when the real mismatch was the tyres' stiffness (the estimate
# grows with the slip the controller adds to reject it; measured on a steady circle at 15 m/s,
# cornering stiffnesses -20 %: 9-18 m off with it at gains 0.2-0.5, 5 mm without; docs/robust.md)
DISTURBANCE_ROWS = (0, 3)
DISTURBANCE_MAX = np.array([5.0, 5.0, 5.0])  # |d| bound [m/s^2, m/s^2, rad/s^2]
DISTURBANCE_MAX_GAP = 5  # control periods between two states beyond which d is not updated


@dataclass
class Command:
    u: np.ndarray                 # (delta [rad], a [m/s^2]), always finite
    level: int = OK               # OK / WARN / ERROR
    message: str = "ok"
    result: MPCResult | None = None
    ref: np.ndarray | None = None  # horizon reference used (Np, 6)
    safe: bool = False            # True when the safe command replaced the MPC
    extra: dict = field(default_factory=dict)
    counts: dict | None = None    # running counts: MPC status classes (solved, inaccurate, budget, fallback) and refused

    @property
    def status_class(self) -> str:
        """solved | inaccurate | budget | fallback (from the MPC), or refused (the safe command)."""
        return self.result.status_class if self.result is not None else REFUSED


@dataclass(frozen=True)
class Checkpoint:
    """What a step that ends in the safe command changes of a core's command history (see
    :meth:`ControllerCore.checkpoint`)."""
    u_prev: np.ndarray
    safe_count: int
    sent: tuple
    servo: tuple
    last_step_ns: int | None


class ControllerCore:
    def __init__(self, cfg: ControllerConfig, *, safe_decel: float = -1.0, u0=None, realtime: bool = False):
        """``realtime``: enforce the per-step wall-clock budget (``time_budget`` x Ts) inside OSQP
        (the real-time node); off, the step is bounded by the iteration cap alone and results do
        not depend on the machine's load (offline runs, PSO, lock-step)."""
        self.cfg = cfg
        self.mpc = MPC(cfg, realtime=True) if realtime else MPC(cfg)
        self.paths = PathFollower(cfg)  # untimed and infeasible timed paths (docs/paths.md)
        self.twist = TwistCompletion(cfg.odometry_twist, cfg.mpc.ts)  # kinematic odometry
        self.safe_decel = float(safe_decel)
        p = cfg.vehicle
        self.u_prev = np.array(u0 if u0 is not None else (0.0, p.mu * p.g), dtype=float)
        self.psi_cont = None
        self.last_stamp_ns = None
        self.last_plan_ns = None  # the time the last plan (mpc.prev_x_pred) starts at
        self.safe_count = 0
        self.steps = 0
        # the commands sent: the state is predicted over the actuation delay and, when it was
        # measured before the step time, from its stamp to the step time (lpv_mpc_controller/delay.py)
        s = cfg.mpc
        self.dist_gain = float(s.disturbance_gain)
        self.delay = DelayCompensator(s.actuation_delay, p, self.u_prev, vx_floor=cfg.constraints.vx_min * 0.5,
                                      servo_tau=s.servo_tau, keep_history=self.dist_gain > 0.0)
        self.disturbance = np.zeros(3)  # estimated (Vx', Vy', yaw rate') disturbance
        self._last_meas = None  # (stamp ns, state) of the last state a plan was made from
        self._dist_gap_ns = min(DISTURBANCE_MAX_GAP * s.ts_ns, 1_000_000_000)
        self.last_step_ns = None  # the step time of the last command (= its state's stamp unless older)
        c = cfg.constraints
        self._domain = (c.domain_vx_max, c.domain_vy_max, c.domain_yaw_rate_max, c.domain_position_max,
                        0.5 * c.vx_min)

    def counts(self) -> dict:
        """Running counts of the step outcomes: the MPC's status classes and the refused steps."""
        out = dict(self.mpc.counts)
        out[REFUSED] = self.safe_count
        return out

    def checkpoint(self) -> Checkpoint:
        """The command history, for :meth:`restore`: the previous command, the refused-step
        count, the commands the delay compensator has sent and its servo angles, the last step
        time. The ROS node probes the core before its first command and restores it when the
        answer is the safe command, so that its first real step equals the offline loop's. A
        safe command also resets the MPC's plan and the disturbance estimate, both empty before
        a first command."""
        d = self.delay
        return Checkpoint(self.u_prev.copy(), self.safe_count, tuple(d.sent), tuple(d.servo), self.last_step_ns)

    def restore(self, cp: Checkpoint) -> None:
        """Back to the command history of :meth:`checkpoint`."""
        self.u_prev = cp.u_prev.copy()
        self.safe_count = cp.safe_count
        d = self.delay
        d.sent.clear()
        d.sent.extend(cp.sent)
        d.servo.clear()
        d.servo.extend(cp.servo)
        self.last_step_ns = cp.last_step_ns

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
        self.disturbance[:] = 0.0
        self._last_meas = None
        self.mpc.set_disturbance(None)
        return Command(u=self.u_prev.copy(), level=level, message=reason, safe=True, counts=self.counts())

    def _disturbed_vy_reference(self, ref, d_r: float):
        """The horizon reference with the lateral velocity the car needs against the estimated
        yaw-acceleration disturbance d_r: at the reference's speed and yaw rate, the tyre forces
        must also produce -Iz d_r of yaw moment with no net lateral force, i.e. a rear-axle force
        Iz d_r / L, i.e. a sideslip Vy = -Iz d_r Vx / (L Cr) (the model's linear rear tyre). With
        the thesis's reference Vy = 0 the cost would hold that sideslip against the position error
        and leave a steady offset (0.077 m of 0.256 m with the shipped weights, docs/robust.md)."""
        p = self.cfg.vehicle
        ref = np.array(ref, dtype=float)
        ref[:, 1] = (-p.inertia_z * d_r / ((p.lf + p.lr) * p.cornering_rear)) * ref[:, 0]
        return ref

    def _update_disturbance(self, t_ns: int, x) -> None:
        """d <- d + g (x - x_pred) / dt on the Vx', Vy', yaw-rate' rows, x_pred: the last accepted state
        predicted to t_ns (model + d, commands as applied); skipped after a gap or outside the domain."""
        if self._last_meas is None:
            return
        t0, x0 = self._last_meas
        if not 0 < t_ns - t0 <= self._dist_gap_ns:
            return
        xp = self.delay.predict_to(t0, x0, t_ns, self.disturbance)
        if not self.delay.last_ok:
            return
        dt = (t_ns - t0) / NS_PER_S
        d = self.disturbance.copy()
        for k, row in ((0, 0), (1, 1), (2, 3)):
            if row in DISTURBANCE_ROWS:
                d[k] += self.dist_gain * (x[row] - xp[row]) / dt
        if np.all(np.isfinite(d)):
            np.clip(d, -DISTURBANCE_MAX, DISTURBANCE_MAX, out=self.disturbance)

    def domain_problem(self, x) -> str:
        """Why the finite state x is outside the model's domain ("" when inside)."""
        vx_max, vy_max, r_max, p_max, vx_lo = self._domain
        vx, vy, psi, r, px, py = x
        if vx < vx_lo:
            return f"Vx = {vx:.2f} m/s is outside the model's domain (Vx >= {vx_lo:.2f} m/s)"
        if vx > vx_max:
            return f"Vx = {vx:.3g} m/s is outside the model's domain (|Vx| <= {vx_max:g} m/s, domain_vx_max)"
        if abs(vy) > vy_max:
            return f"Vy = {vy:.3g} m/s is outside the model's domain (|Vy| <= {vy_max:g} m/s, domain_vy_max)"
        if abs(r) > r_max:
            return (f"yaw rate = {r:.3g} rad/s is outside the model's domain (|psidot| <= {r_max:g} rad/s, "
                    "domain_yaw_rate_max)")
        if abs(px) > p_max or abs(py) > p_max:
            return (f"position ({px:.3g}, {py:.3g}) m is outside the state domain (|X|, |Y| <= {p_max:g} m, "
                    "domain_position_max)")
        if abs(psi) > PSI_MAX:
            return f"psi = {psi:.3g} rad is outside the state domain (|psi| <= {PSI_MAX:g} rad)"
        return ""

    def reference_domain_problem(self, ref) -> str:
        """Why the horizon reference asks for a speed or yaw rate outside the model's domain ("" if not)."""
        v_ref, r_ref = speed_and_yaw_rate_max(ref)
        if v_ref <= self._domain[0] and r_ref <= self._domain[2]:
            return ""
        return (f"reference path rejected: it asks for {v_ref:.3g} m/s and {r_ref:.3g} rad/s, outside the "
                f"model's domain (domain_vx_max {self._domain[0]:g} m/s, domain_yaw_rate_max {self._domain[2]:g} rad/s)")

    def compute(self, t_ns: int, x_meas, waypoints: Waypoints | None, now_ns: int | None = None) -> Command:
        """One control step from the state [Vx, Vy, psi, psidot, X, Y] measured at ``t_ns`` and the
        reference waypoints. ``now_ns``: the step time when it is later than the state's stamp (a
        real-time tick with an older state): the state is predicted to it with the commands already
        sent, and the plan starts there. Default: the state's stamp (lock-step, offline)."""
        t_step = int(t_ns) if now_ns is None else max(int(t_ns), int(now_ns))
        cmd = self._compute(t_ns, x_meas, waypoints, t_step)
        if self.last_step_ns is None or t_step >= self.last_step_ns:
            self.delay.record(t_step, cmd.u)  # what the actuator applies from t_step + delay
        return cmd

    def _compute(self, t_ns: int, x_meas, waypoints: Waypoints | None, t_step: int) -> Command:
        try:
            x = np.asarray(x_meas, dtype=float)
        except (TypeError, ValueError):
            return self.safe_command(f"state is malformed: {x_meas!r:.80}")
        if x.shape != (6,):
            return self.safe_command(f"state is malformed: shape {x.shape}, expected 6 values")
        if not math.isfinite(x.sum()):
            bad = [f"{n} = {v}" for n, v in zip(STATE_NAMES, x) if not math.isfinite(v)]
            if bad:
                hint = (" (psi is NaN when the orientation is not a unit quaternion)"
                        if not math.isfinite(x[2]) else "")
                return self.safe_command("state is not finite: " + ", ".join(bad) + hint)
        problem = self.domain_problem(x)  # cheap scalar tests; also catches sums that overflow
        if problem:
            return self.safe_command(problem)
        if self.last_stamp_ns is not None and (t_ns < self.last_stamp_ns or t_step <= self.last_step_ns):
            return self.safe_command(
                f"state stamp {t_ns / NS_PER_S:.3f} s is not after the previous {self.last_stamp_ns / NS_PER_S:.3f} s",
                level=WARN)
        if waypoints is None:
            return self.safe_command("no reference path received yet", level=WARN)
        try:
            waypoints.validate(self._domain[3])
        except WaypointError as exc:
            return self.safe_command(f"reference path rejected: {exc}")
        x = self.twist.complete(t_ns, x, self.last_plan_ns, self.mpc.prev_x_pred)
        psi = float(x[2])
        if self.psi_cont is not None:
            psi = self.psi_cont + (psi - self.psi_cont + math.pi) % (2 * math.pi) - math.pi
        s = self.cfg.mpc
        x = x.copy()
        x[2] = psi
        x_meas_cont = x
        dist = None
        if self.dist_gain > 0.0:
            self._update_disturbance(t_ns, x)
            dist = self.disturbance
        # the command decided now acts from t_step + delay: plan from the state predicted there
        t_plan = t_step + self.delay.delay_ns
        if t_plan > t_ns:
            x = self.delay.predict_to(t_ns, x, t_plan, dist)
        checked = None  # the reference already checked against the domain
        try:
            if waypoints.kind == TIMED:  # an untimed path has no timing to sample (all stamps equal)
                (ref, flag), note = horizon_reference(waypoints, t_plan, s.ts_ns, s.horizon, x[2]), ""
                if not flag & IN_PAST:
                    # a timed path that asks for more than the model's domain is refused, not followed
                    problem = self.reference_domain_problem(ref)
                    if problem:
                        return self.safe_command(problem)
                    checked = ref
            if self.paths.handles(waypoints):  # untimed / infeasible timed: planned from the geometry
                ref, flag, note = self.paths.horizon_reference(waypoints, x, x[2])
        except WaypointError as exc:
            return self.safe_command(f"reference path rejected: {exc}")
        if flag & IN_PAST:
            return self.safe_command("reference path lies entirely in the past")
        problem = "" if ref is checked else self.reference_domain_problem(ref)
        if problem:
            return self.safe_command(problem)
        level, message = OK, "ok"
        if flag & (EXTRAPOLATED | STARTS_LATER):
            level, message = WARN, ("reference path does not cover the horizon: extended along its last segment"
                                    if flag & EXTRAPOLATED else "reference path starts after the current time")
        if note:
            level, message = WARN, note
        if t_plan > t_ns and not self.delay.last_ok:
            level, message = WARN, "delay prediction left the model's domain: planned from the measured state"
        if self.cfg.formulation == "lti" and self.mpc.operating_point is None:
            p = self.cfg.vehicle
            self.mpc.set_operating_point([ref[0, 0], 0.0, ref[0, 2], 0.0, ref[0, 4], ref[0, 5]],
                                         [0.0, p.mu * p.g])
        if self.last_plan_ns is not None:  # align the previous plan by elapsed time, not by one index
            self.mpc.advance(round((t_plan - self.last_plan_ns) / s.ts_ns))
        servo0 = self.delay.servo_at(t_plan) if self.delay.servo_tau > 0.0 else None
        if dist is not None:
            self.mpc.set_disturbance(dist)
            if dist[2] != 0.0:
                ref = self._disturbed_vy_reference(ref, dist[2])
        res = self.mpc.step(x, self.u_prev, ref, servo0)
        if not math.isfinite(res.u[0] + res.u[1]):  # never reached in the tests; never a NaN out
            self.mpc.reset()
            return self.safe_command(f"the MPC returned a non-finite command ({res.status})")
        cls = res.status_class
        qp_note = ""
        if cls == "fallback":
            qp_note = f"QP failed ({res.status}); applied the shifted previous plan"
        elif cls == "budget":
            qp_note = (f"QP out of its time budget or iteration cap ({res.status}, "
                       f"{res.qp_iterations} iterations); applied the best iterate")
        if qp_note:  # both said when the reference had a warning of its own
            level, message = WARN, (qp_note if level == OK else f"{message}; {qp_note}")
        self.psi_cont = psi
        self._last_meas = (int(t_ns), x_meas_cont)
        self.last_stamp_ns = int(t_ns)
        self.last_step_ns = t_step
        self.last_plan_ns = t_plan
        self.u_prev = res.u.copy()
        self.steps += 1
        return Command(u=res.u.copy(), level=level, message=message, result=res, ref=ref,
                       extra={"coverage": flag}, counts=self.counts())
