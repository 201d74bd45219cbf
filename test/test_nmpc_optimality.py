"""nmpc's converged plan is the optimum of the nonlinear horizon problem.

At 20 states sampled along each thesis scenario, an independent NLP solver (scipy SLSQP, started
from the "hold the last input" plan) solves the same problem: nonlinear Euler prediction over Np
steps, cost sum (x - x_ref)' Q (x - x_ref) + du' R du + slack_weight * |s|^2, hard input limits,
soft Vx / Vy / Vx' limits with one slack per family. At each state, both directions: nmpc's cost
is not above the reference optimum's, nor below it, by more than REL of the larger (a plan that
beats the reference is either infeasible or the reference did not converge); or, where the costs
are at rounding level (the ramp, whose closed loop tracks to 1e-12: costs of 1e-27 to 1e-19,
below SLSQP's precision), the two plans agree to PLAN_TOL of the increment limits.
"""
import dataclasses

import numpy as np
import pytest
from scipy.optimize import minimize

from av_foundation.model import dynamics
from av_foundation.params import thesis_preset
from lpv_mpc_av.sim import simulate
from lpv_mpc_controller.mpc import MPC
from av_foundation.references import make_reference
from lpv_mpc_controller.horizon import horizon_reference
from reference_publisher.sampling import sample_waypoints


class HorizonNLP:
    def __init__(self, cfg, x0, u_prev, ref):
        self.cfg, self.x0, self.u_prev, self.ref = cfg, np.asarray(x0), np.asarray(u_prev), ref
        self.N, self.Nc = cfg.mpc.horizon, cfg.mpc.control_horizon
        self.q = np.asarray(cfg.weights.q)
        self.r = np.asarray(cfg.weights.r)

    def inputs(self, du):
        du = du.reshape(self.Nc, 2)
        u = self.u_prev + np.cumsum(du, axis=0)
        return np.vstack([u, np.repeat(u[-1:], self.N - self.Nc, axis=0)])

    def rollout(self, du):
        p, ts, vmin = self.cfg.vehicle, self.cfg.mpc.ts, self.cfg.constraints.vx_min
        xs = np.empty((self.N + 1, 6))
        xs[0] = self.x0
        for i, u in enumerate(self.inputs(du)):
            x = xs[i].copy()
            x[0] = max(x[0], vmin)
            xs[i + 1] = xs[i] + ts * np.array(dynamics(x, u, p))
        return xs

    def soft_rows(self, du):
        """(lower-bounded rows - lo, hi - upper-bounded rows) per family, each must be >= -s."""
        c, xs = self.cfg.constraints, self.rollout(du)
        vx, vy = xs[1:, 0], xs[1:, 1]
        acc = np.diff(xs[:, 0]) / self.cfg.mpc.ts
        return [np.concatenate([vx - c.vx_min, c.vx_max - vx]),
                np.concatenate([c.vy_ratio * vx - vy, vy + c.vy_ratio * vx]),
                np.concatenate([acc - c.accel_min, c.accel_max - acc])]

    def cost(self, du, s=None):
        xs = self.rollout(du)
        e = xs[1:] - self.ref
        w = np.tile(self.q, (self.N, 1))
        w[-1] *= self.cfg.mpc.terminal_weight
        if s is None:  # the best slacks for this plan
            s = np.array([max(0.0, -np.min(r)) for r in self.soft_rows(du)])
        return float(np.sum(w * e * e) + np.sum(np.tile(self.r, self.Nc) * du * du)
                     + self.cfg.mpc.slack_weight * np.sum(s * s))

    def solve(self):
        c, nd = self.cfg.constraints, 2 * self.Nc
        bounds = [(-c.ddelta_max, c.ddelta_max), (-c.daccel_max, c.daccel_max)] * self.Nc + [(0, None)] * 3
        T = np.tril(np.ones((self.Nc, self.Nc)))
        cons = [{"type": "ineq", "fun": lambda z: c.delta_max - (self.u_prev[0] + T @ z[:nd:2])},
                {"type": "ineq", "fun": lambda z: c.delta_max + (self.u_prev[0] + T @ z[:nd:2])},
                {"type": "ineq", "fun": lambda z: np.concatenate(
                    [r + z[nd + k] for k, r in enumerate(self.soft_rows(z[:nd]))])}]
        res = minimize(lambda z: self.cost(z[:nd], z[nd:]), np.zeros(nd + 3), method="SLSQP",
                       bounds=bounds, constraints=cons, options={"maxiter": 500, "ftol": 1e-12})
        return res


REL = 1e-6  # the costs agree to this fraction of the larger (measured: 5e-8 at most where they are not at rounding level)
FLOOR = 1e-30  # only so that two costs of exactly zero agree
PLAN_TOL = 1e-4  # or the plans agree to this fraction of the increment limits (measured: 1e-5 at most there)


@pytest.mark.parametrize("scenario", ["ramp", "parabola", "u_shape"])
def test_nmpc_plan_matches_independent_nlp_optimum(scenario):
    ref_traj = make_reference(scenario)
    lpv_run = simulate(ref_traj, thesis_preset(scenario, "lpv"), compute_metrics=False)
    cfg = thesis_preset(scenario, "nmpc")
    cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, eps_abs=1e-8, eps_rel=1e-8, nmpc_tol=1e-9,
                                              nmpc_max_iter=50, max_iter=20000))
    wp = sample_waypoints(ref_traj, 0, len(lpv_run.t) + 20, cfg.mpc.ts_ns)
    nd = 2 * cfg.mpc.control_horizon
    du_max = np.tile([cfg.constraints.ddelta_max, cfg.constraints.daccel_max], cfg.mpc.control_horizon)
    for k in np.linspace(1, len(lpv_run.inputs) - 1, 20).astype(int):
        x0, u_prev = lpv_run.states[k], lpv_run.inputs[k - 1]
        ref, _ = horizon_reference(wp, int(k * cfg.mpc.ts_ns), cfg.mpc.ts_ns, cfg.mpc.horizon, x0[2])
        res = MPC(cfg).step(x0, u_prev, ref)
        assert res.solved, (k, res.status)
        nlp = HorizonNLP(cfg, x0, u_prev, ref)
        sol = nlp.solve()
        assert sol.success, (k, sol.message)
        du_nmpc, du_nlp = res.du_plan.ravel(), sol.x[:nd]
        j_nmpc, j_nlp = nlp.cost(du_nmpc), nlp.cost(du_nlp)  # each with its plan's best slacks
        costs_agree = abs(j_nmpc - j_nlp) <= REL * max(j_nmpc, j_nlp) + FLOOR
        plan_gap = float(np.max(np.abs(du_nmpc - du_nlp) / du_max))
        assert costs_agree or plan_gap <= PLAN_TOL, (k, j_nmpc, j_nlp, plan_gap)
