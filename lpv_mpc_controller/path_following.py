"""The controller's path follower: which paths it takes over from the time-indexed reference
(untimed ones, timed ones failing :func:`av_foundation.path_plan.check_timed`), their plans and the
vehicle's projection on them. The plans themselves: :mod:`av_foundation.path_plan` (docs/paths.md).
"""
from __future__ import annotations

import hashlib

import numpy as np

from av_foundation.path_plan import PathPlan, check_timed, plan_path
from av_foundation.waypoints import INFEASIBLE_TIMED, PATH_END, UNTIMED, WaypointError, Waypoints


def path_key(wp: Waypoints, frame: str = "") -> tuple:
    """What makes two paths the same for the follower, computed once per Waypoints object (the
    first call's ``frame`` stays: the node's path intake gives the message's frame): the kind, the
    frame and a digest of the bytes of x and y, and of the stamps for a timed path only. An
    untimed path's stamps are all equal to its header stamp, which a planner sets anew at each
    publication (Nav2): re-stamped, the same geometry keeps its plan."""
    key = getattr(wp, "_path_key", None)
    if key is None:  # (not wp.kind: that validates, which is the core's to do with its limits)
        t = np.asarray(wp.t_ns)
        untimed = t.shape[0] > 0 and bool(np.all(t == t[0]))
        h = hashlib.blake2b(digest_size=16)
        for a in (wp.x, wp.y) if untimed else (wp.x, wp.y, t):
            h.update(np.ascontiguousarray(a, dtype=float if a is not t else np.int64).tobytes())
        key = (untimed, frame, len(wp), h.digest())
        wp._path_key = key
    return key


def _same_path(a: Waypoints, b: Waypoints) -> bool:
    return (a is b) or path_key(a) == path_key(b)


class PathFollower:
    """The controller core's path follower: which paths it takes over from the time-indexed
    reference (untimed ones, timed ones failing :func:`check_timed`), their plans, the projection.

    A path equal to the one in use (:func:`path_key`: the same geometry re-published, for an
    untimed path whatever its stamps) keeps the plan and the projection;
    a different one is planned anew and the vehicle is re-projected onto it near its position and
    heading (see :meth:`PathPlan.project`): in the step, or (real time, :meth:`plan_in_background`)
    in a worker thread while the steps keep the plan in use, swapped in when it is ready."""

    def __init__(self, cfg):
        self.settings = cfg.path
        self.constraints = cfg.constraints
        self.ts = cfg.mpc.ts
        self.n = cfg.mpc.horizon
        self.source: Waypoints | None = None
        self.plan: PathPlan | None = None
        self.note = ""
        self.s = None          # arc length of the last projection (None: none on this plan)
        self.v_ref = None      # the reference speed planned for now by the previous step
        self.replans = 0
        self.executor = None   # plan_in_background's executor (None: plans are made in the step)
        self.pending = None    # (path_key, Future) of the plan being made off the step

    def reset(self) -> None:
        """Forget the path in use, the projection and the reference speed (the next path is
        planned anew and the vehicle projected onto it from scratch)."""
        self.source = self.plan = self.s = self.v_ref = self.pending = None
        self.note = ""

    def handles(self, wp: Waypoints) -> bool:
        """True for a (validated) untimed path and for a timed path its stamps make infeasible."""
        if wp.kind == UNTIMED:
            return True
        if wp._feasibility is None:
            wp._feasibility = check_timed(wp, self.constraints, self.settings.feasibility_margin)
        return not wp._feasibility.feasible

    def plan_in_background(self, executor=None) -> None:
        """From now on, a new path is planned off the control step (real time): the steps keep
        the plan in use until the new one is ready, then swap to it (the projection starts anew).
        ``executor``: where plans run (``submit(fn, *args)`` -> a Future; default: one worker
        thread). The first plan is made in the step: there is nothing to keep meanwhile."""
        if executor is None:
            from concurrent.futures import ThreadPoolExecutor
            executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="path_plan")
        self.executor = executor

    def _use(self, wp: Waypoints) -> None:
        if self.source is not None and _same_path(self.source, wp):
            self.source = wp
            if self.pending is not None:
                self.pending[1].cancel()
                self.pending = None
            return
        note = "" if wp.kind == UNTIMED else wp._feasibility.message
        if self.executor is not None and self.plan is not None:
            key = path_key(wp)
            if self.pending is None or self.pending[0] != key:
                if self.pending is not None:
                    self.pending[1].cancel()  # superseded (runs on if it started: its result is dropped)
                self.pending = (key, self.executor.submit(self._plan, wp))
            future = self.pending[1]
            if not future.done():
                return  # the plan in use meanwhile
            plan = future.result()  # (a planning error is raised here, as in the step)
        else:
            plan = self._plan(wp)
        self.source, self.plan, self.note, self.pending = wp, plan, note, None
        self.s = None
        self.replans += 1

    def _plan(self, wp: Waypoints) -> PathPlan:
        """The plan of ``wp`` (no state of the follower read or written: it may run in a thread)."""
        if wp.kind == UNTIMED:
            return plan_path(wp.x, wp.y, self.settings, self.constraints, ts=self.ts, horizon=self.n)
        # the timed path's own speeds (segment chords over stamps) as the target profile
        seg = np.hypot(np.diff(wp.x), np.diff(wp.y))
        keep = np.concatenate([[True], seg > 1e-6])
        sv = np.diff(wp.t_ns[keep]).astype(float) / 1e9
        xk, yk = wp.x[keep], wp.y[keep]
        if xk.shape[0] < 2:
            raise WaypointError("timed path does not move: no geometry to follow")
        vs = np.hypot(np.diff(xk), np.diff(yk)) / sv
        s_mid = np.cumsum(np.hypot(np.diff(xk), np.diff(yk))) - 0.5 * np.hypot(np.diff(xk), np.diff(yk))
        return plan_path(xk, yk, self.settings, self.constraints, ts=self.ts, horizon=self.n,
                         v_target=lambda s: np.interp(s, s_mid, vs), v_end=float(vs[-1]), stop_at_end=False)

    def horizon_reference(self, wp: Waypoints, x, psi_now: float):
        """(ref (n, 6), flags, note) for the measured state x = [Vx, Vy, psi, psidot, X, Y]:
        ``note`` is a warning for the diagnostics ('' when none)."""
        self._use(wp)
        plan = self.plan
        self.s = plan.project(float(x[4]), float(x[5]), float(x[2]), self.s, self.settings.projection_window)
        # the reference speed continues from the previous step's plan (across replans too), not
        # from the measured speed: anchored on the measurement it would follow a vehicle that
        # falls behind (drag, tyre scrub) instead of asking it to speed up. At the start: Vx.
        v0 = float(x[0]) if self.v_ref is None else self.v_ref
        ref, flag = plan.horizon(self.s, v0, self.n, self.ts, psi_now)
        self.v_ref = float(ref[0, 0])
        note = self.note
        if note:
            flag |= INFEASIBLE_TIMED
        if flag & PATH_END:
            end = (f"holding Vx = {plan.v[-1]:.2f} m/s (just above vx_min) along its last tangent: stop the "
                   "vehicle below the controller's domain by other means" if plan.stop_at_end else
                   f"continuing along its last tangent at {plan.v[-1]:.2f} m/s")
            note = (note + "; " if note else "") + f"reached the end of the path ({plan.length:.1f} m): " + end
        return ref, flag, note
