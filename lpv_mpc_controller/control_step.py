"""The command of one controller-node step, short of the ROS messages: the frame rule (no tf2:
the state and the reference must share a frame, docs/controller_node.md "Frames"), the mode's
staleness rule, :meth:`ControllerCore.compute`, and the safe command whenever any of it fails
(an exception included: the node stays up). No ROS imports.
"""
from __future__ import annotations

import math
import traceback

import numpy as np

from av_foundation.msg_math import NS_PER_S
from lpv_mpc_controller.core import ERROR, Command, ControllerCore


def warm_up(cfg) -> None:
    """A few steps of a throw-away core on a straight line, so the first real step does not pay
    for first-call costs (imports, OSQP set-up paths): they would count as deadline misses."""
    from av_foundation.waypoints import Waypoints
    core = ControllerCore(cfg)
    ts_ns = cfg.mpc.ts_ns
    n = cfg.mpc.horizon + 8
    t = np.arange(n, dtype=np.int64) * ts_ns
    v = 10.0
    wp = Waypoints(t_ns=t, x=v * t / NS_PER_S, y=np.zeros(n), yaw=np.zeros(n))
    for k in range(3):
        core.compute(k * ts_ns, np.array([v, 0.0, 0.0, 0.0, v * k * ts_ns / NS_PER_S, 0.0]), wp)


class Stepper:
    """``path_frame`` / ``state_frame``: the frames the node's parameters require ("" = none);
    ``policy``: the mode (staleness, the core's step time); ``faults``: a FaultInjector."""

    def __init__(self, core: ControllerCore, policy, faults, counters, *, path_frame: str = "",
                 state_frame: str = ""):
        self.core = core
        self.policy = policy
        self.faults = faults
        self.counters = counters
        self.expect_path_frame = path_frame
        self.expect_state_frame = state_frame

    def frame_problem(self, state_frame: str, step_path) -> str | None:
        """Why a state in ``state_frame`` cannot be used with ``step_path`` = (waypoints, frame)."""
        wp, pf = step_path
        if pf is None or wp is None:
            return None
        if self.expect_path_frame and pf != self.expect_path_frame:
            return f"reference path is in frame '{pf}', but path_frame requires '{self.expect_path_frame}'"
        want = self.expect_state_frame or pf
        if state_frame != want:
            src = "state_frame requires" if self.expect_state_frame else "the reference path is in"
            return (f"state is in frame '{state_frame}' but {src} '{want}' (frame mismatch; no tf2 here: "
                    "publish both in one frame or set path_frame/state_frame)")
        return None

    def command(self, s, now_ns: int, step_path, forced: str | None, *, log, last_cmd, safe_decel: float) -> Command:
        """The command for the state ``s`` at node time ``now_ns`` with ``step_path``; ``forced``:
        the safe command for this reason. Any exception gives the safe command (ERROR, counted,
        logged through ``log(level, key, text)``), or, when even that fails, :meth:`emergency`."""
        try:
            return self._compute(s, now_ns, step_path, forced)
        except Exception as exc:  # noqa: BLE001 - any failure of a step: the safe command
            self.counters.internal_errors += 1
            reason = f"internal error in the control step: {type(exc).__name__}: {exc}: safe command"
            log(ERROR, "internal:step", reason + "\n" + traceback.format_exc())
            try:
                return self.core.safe_command(reason)
            except Exception:  # noqa: BLE001
                return self.emergency(reason, last_cmd, safe_decel)

    def _compute(self, s, now_ns: int, step_path, forced: str | None) -> Command:
        core = self.core
        self.faults.maybe_raise("step")
        if forced:
            return core.safe_command(forced)
        problem = self.frame_problem(s.frame, step_path)
        if problem:
            self.counters.frame_errors += 1
            return core.safe_command(problem)
        # staleness is a real-time notion: in lock-step every state is answered as of its own stamp
        # (a plant waits for it; a player's clock may run ahead of a node that queues its states)
        stale = self.policy.stale(s, now_ns)
        if stale:
            return core.safe_command(stale)
        # real time: a state older than this tick (odometry slower than the control rate, latency)
        # is predicted to the tick with the commands already sent (ControllerCore.compute)
        cmd = core.compute(s.t_ns, s.x, step_path[0], now_ns=self.policy.core_now(now_ns))
        u = np.asarray(cmd.u, dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):  # never a NaN on the wire
            cmd = core.safe_command(f"controller produced a non-finite command {u}")
        return cmd

    def emergency(self, reason: str, last_cmd, safe_decel: float) -> Command:
        """The safe command when even the core's safe_command failed: previous steering, the
        acceleration one rate step toward ``safe_decel`` (from ``last_cmd``, the last command message sent)."""
        c = self.core.cfg.constraints
        delta, a = (list(last_cmd.position) if last_cmd is not None else [0.0, 0.0])[:2]
        delta = float(np.clip(delta if math.isfinite(delta) else 0.0, -c.delta_max, c.delta_max))
        a = a if math.isfinite(a) else 0.0
        a = a + float(np.clip(safe_decel - a, -c.daccel_max, c.daccel_max))
        return Command(u=np.array([delta, a]), level=ERROR, message=reason, safe=True)
