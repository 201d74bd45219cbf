"""Actuation-delay compensation: predict the state forward over the delay with the commands
already sent, then optimise from there (the scheme of Autoware's MPC lateral controller). The same
prediction carries a state measured before the step time (odometry slower than the control rate,
transport latency) to the step time: :meth:`DelayCompensator.predict_to`.

A command sent at time t reaches the wheels at t + d (``actuation_delay`` d). Whatever the
controller decides at t can therefore only act from t + d on; what happens in [t, t + d) is
already fixed by the commands sent in [t - d, t). :meth:`DelayCompensator.predict` integrates the
controller's own prediction model (the nonlinear bicycle model with the controller's vehicle
parameters, RK4) over [t, t + d) with those commands held zero-order, as the actuator applies
them, and the MPC then plans from the predicted state at t + d against the reference at t + d.

Before any command was sent the actuator holds ``u0`` (the core's initial input). A prediction
that leaves the model's domain (non-finite, or Vx below ``vx_floor``) is not used: the measured
state is returned instead and :attr:`DelayCompensator.last_ok` is False (the core reports it).

Steering servo (``servo_tau`` > 0, the controller's assumed first-order lag): the road-wheel angle
is the servo's output, not the command. The compensator estimates it open-loop from the commands
it sent: a command passes the delay, then the servo (delta_s' = (u_applied - delta_s) / tau, solved
exactly per piecewise-constant segment). :meth:`DelayCompensator.servo_at` gives the angle at any
time (the MPC starts its plan from ``servo_at(t + delay)``), and the predictions integrate the
vehicle together with the servo (RK4 on the seven states).

Disturbance (offset-free tracking, lpv_mpc_controller/core.py): the predictions may add a constant
disturbance d = (Vx', Vy', yaw rate') to the model's right-hand side.
No ROS imports.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from av_foundation.model import rk4_step
from av_foundation.params import VehicleParams
from av_foundation import model
from av_foundation.compiled import jit

# integration step of the forward prediction [s]: 10 ms RK4 is exact to far below the
# measurement noise of any odometry over delays of a few hundred milliseconds
MAX_SUBSTEP_S = 0.01
# with the servo or ``keep_history``: how far back the commands (and the servo's angle) stay
# recoverable before the last command, for predictions from states stamped earlier [ns]
HISTORY_NS = 1_000_000_000


@jit
def rk4_servo(x0, x1, x2, x3, x4, x5, s, uc, a, dt, substeps, tau, d0, d1, d3, P):
    """``substeps`` RK4 steps of size dt / substeps of the model with a first-order steering servo
    (angle s, command uc held, time constant tau > 0; tau = 0: the angle is uc) and a constant
    disturbance (d0, d1, d3) on Vx', Vy', yaw rate'. Returns the six states and the servo angle."""
    h = dt / substeps
    h2, h6 = 0.5 * h, h / 6.0
    if tau <= 0.0:
        s = uc
    it = 1.0 / tau if tau > 0.0 else 0.0
    for _ in range(substeps):
        k10, k11, k12, k13, k14, k15 = model.rhs(x0, x1, x2, x3, s, a, P)
        k16 = (uc - s) * it
        s2 = s + h2 * k16
        k20, k21, k22, k23, k24, k25 = model.rhs(x0 + h2 * (k10 + d0), x1 + h2 * (k11 + d1), x2 + h2 * k12,
                                                 x3 + h2 * (k13 + d3), s2, a, P)
        k26 = (uc - s2) * it
        s3 = s + h2 * k26
        k30, k31, k32, k33, k34, k35 = model.rhs(x0 + h2 * (k20 + d0), x1 + h2 * (k21 + d1), x2 + h2 * k22,
                                                 x3 + h2 * (k23 + d3), s3, a, P)
        k36 = (uc - s3) * it
        s4 = s + h * k36
        k40, k41, k42, k43, k44, k45 = model.rhs(x0 + h * (k30 + d0), x1 + h * (k31 + d1), x2 + h * k32,
                                                 x3 + h * (k33 + d3), s4, a, P)
        k46 = (uc - s4) * it
        x0 += h6 * (k10 + 2.0 * k20 + 2.0 * k30 + k40) + h * d0
        x1 += h6 * (k11 + 2.0 * k21 + 2.0 * k31 + k41) + h * d1
        x2 += h6 * (k12 + 2.0 * k22 + 2.0 * k32 + k42)
        x3 += h6 * (k13 + 2.0 * k23 + 2.0 * k33 + k43) + h * d3
        x4 += h6 * (k14 + 2.0 * k24 + 2.0 * k34 + k44)
        x5 += h6 * (k15 + 2.0 * k25 + 2.0 * k35 + k45)
        s += h6 * (k16 + 2.0 * k26 + 2.0 * k36 + k46)
    return x0, x1, x2, x3, x4, x5, s


class DelayCompensator:
    """Keeps the commands sent over the last ``delay`` seconds and predicts across the delay."""

    def __init__(self, delay_s: float, vehicle: VehicleParams, u0, *, vx_floor: float = 0.5,
                 servo_tau: float = 0.0, keep_history: bool = False):
        if not (math.isfinite(delay_s) and delay_s >= 0.0):
            raise ValueError(f"actuation delay must be a finite number >= 0, got {delay_s!r}")
        if not (math.isfinite(servo_tau) and servo_tau >= 0.0):
            raise ValueError(f"servo time constant must be a finite number >= 0, got {servo_tau!r}")
        self.delay_ns = int(round(delay_s * 1e9))
        self.vehicle = vehicle
        self._P = model.params_tuple(vehicle)
        self.servo_tau = float(servo_tau)
        self.history_ns = HISTORY_NS if (self.servo_tau > 0.0 or keep_history) else 0
        self.u0 = (float(u0[0]), float(u0[1]))
        self.vx_floor = float(vx_floor)
        self.sent: deque = deque()   # (t_sent_ns, (delta, a)), increasing t_sent
        self.servo: deque = deque()  # (t_ns, servo angle at t), at the commands' send times
        self.last_ok = True

    def reset(self, u0=None) -> None:
        self.sent.clear()
        self.servo.clear()
        if u0 is not None:
            self.u0 = (float(u0[0]), float(u0[1]))
        self.last_ok = True

    def record(self, t_ns: int, u) -> None:
        """The command ``u`` was sent at ``t_ns`` (a later or equal stamp than the previous one;
        a re-sent stamp replaces the command recorded for it)."""
        t_ns = int(t_ns)
        u = (float(u[0]), float(u[1]))
        if self.servo_tau > 0.0:  # the servo's angle at t_ns, from the commands before this one
            angle = self.servo_at(t_ns)
            while self.servo and self.servo[-1][0] >= t_ns:
                self.servo.pop()
            self.servo.append((t_ns, angle))
            while len(self.servo) >= 2 and self.servo[1][0] <= t_ns - self.history_ns:
                self.servo.popleft()
        while self.sent and self.sent[-1][0] >= t_ns:
            self.sent.pop()
        self.sent.append((t_ns, u))
        # keep what can still be applied after t_ns (with a history: after t_ns - history and the
        # servo's oldest kept angle): the last command sent at or before that time - delay, and all after it
        keep = t_ns - self.history_ns
        if self.servo_tau > 0.0:
            keep = min(keep, self.servo[0][0])
        horizon = keep - self.delay_ns
        while len(self.sent) >= 2 and self.sent[1][0] <= horizon:
            self.sent.popleft()

    def servo_at(self, s_ns: int) -> float:
        """The steering servo's angle at ``s_ns`` (servo_tau > 0; otherwise the applied command's), from
        the last kept angle at or before s_ns and the applied commands since (exact first-order
        response). Before the first command: u0's angle; before the oldest kept angle: that angle."""
        s_ns = int(s_ns)
        if self.servo_tau <= 0.0:
            return self.applied(s_ns)[0]
        t_a, angle = None, self.u0[0]
        for t, a in self.servo:
            if t <= s_ns or t_a is None:
                t_a, angle = t, a
            if t > s_ns:
                break
        if t_a is None or t_a >= s_ns:
            return angle
        for a, b, u in self.schedule(t_a, s_ns):
            angle = u[0] + (angle - u[0]) * math.exp(-(b - a) / 1e9 / self.servo_tau)
        return angle

    def applied(self, s_ns: int):
        """The input the actuator applies at time ``s_ns``: the last command sent at or before
        s - delay (``u0`` before the first one)."""
        t_cmd = int(s_ns) - self.delay_ns
        u = None
        for t_sent, cmd in self.sent:
            if t_sent <= t_cmd:
                u = cmd
            else:
                break
        if u is None:
            # commands older than the buffer were dropped only when a newer one applies
            u = self.u0
        return u

    def schedule(self, t_ns: int, end_ns: int | None = None) -> list[tuple[int, int, tuple]]:
        """Piecewise-constant applied input over [t, end) (default end: t + delay): (start ns, end ns,
        u) segments."""
        t_ns = int(t_ns)
        end = t_ns + self.delay_ns if end_ns is None else int(end_ns)
        cuts = sorted({t_sent + self.delay_ns for t_sent, _ in self.sent if t_ns < t_sent + self.delay_ns < end})
        bounds = [t_ns] + cuts + [end]
        return [(a, b, self.applied(a)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

    def predict(self, t_ns: int, x) -> np.ndarray:
        """The state at t + delay from the state ``x`` measured at ``t_ns``."""
        return self.predict_to(t_ns, x, int(t_ns) + self.delay_ns)

    def predict_to(self, t_ns: int, x, end_ns: int, disturbance=None) -> np.ndarray:
        """The state at ``end_ns`` from the state ``x`` measured at ``t_ns`` (end >= t), with the
        commands already sent applied as the actuator applies them (delayed, zero-order hold, through
        the servo when servo_tau > 0), plus the constant ``disturbance`` (Vx', Vy', yaw rate') if given."""
        x = np.asarray(x, dtype=float)
        if int(end_ns) <= int(t_ns):
            self.last_ok = True
            return x.copy()
        xs = tuple(float(v) for v in x)
        d = (0.0, 0.0, 0.0) if disturbance is None else tuple(float(v) for v in disturbance)
        plain = self.servo_tau <= 0.0 and not any(d)
        s = self.servo_at(t_ns) if self.servo_tau > 0.0 else 0.0
        for a, b, u in self.schedule(t_ns, end_ns):
            dt = (b - a) / 1e9
            n = max(1, int(math.ceil(dt / MAX_SUBSTEP_S - 1e-9)))
            if plain:  # (bit-identical to the compensation without servo and disturbance)
                xs = rk4_step(xs, u, dt, self.vehicle, n)
            else:
                *xs, s = rk4_servo(*xs, s, u[0], u[1], dt, n, self.servo_tau, d[0], d[1], d[2], self._P)
                xs = tuple(xs)
            if not (all(math.isfinite(v) for v in xs) and xs[0] >= self.vx_floor):
                self.last_ok = False
                return x.copy()
        self.last_ok = True
        return np.array(xs)
