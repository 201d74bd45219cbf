"""Offset-free tracking (``disturbance_gain``, docs/robust.md): steady tracking error under a steady
model mismatch, for several gains (not a test: prints one table).

Cases, on the shipped default controller (config/controller.yaml, lpv, Np 30 / Nc 15) at 15 m/s:
a straight with a plant of 5x the model's rolling resistance (mu 0.1 against 0.02); a straight with
a constant yaw acceleration of 1 rad/s^2 (road camber, a pulling brake) or a constant lateral
acceleration of 0.3 m/s^2 (side wind) added to the controller's own model; a circle of radius 100 m
with the plant's cornering stiffnesses -20 % / +20 %, or a yaw acceleration of 0.5 rad/s^2. Figure:
the largest position error (distance to the reference point of the same time; on the circle the
radial error) over the last 5 s. Column "with Vy'": the estimator also on the Vy' row (not shipped).
Last rows: the price of the estimator when nothing is mismatched but the state is measured with noise
(the controller's own plant, lane change; Gaussian noise, standard deviations Vx 0.05 m/s, Vy 0.02 m/s,
psi 0.002 rad, yaw rate 0.005 rad/s, X, Y 0.02 m; seed 0): cross-track max [m] and the commands'
steering-rate RMS [rad/s].

Usage: python bench/offset_free.py [--gains 0,0.2,0.5,1] [--only TEXT]
"""
import argparse
import dataclasses
import math

import numpy as np

from av_foundation import params as P
from lpv_mpc_av.sim import reference_waypoints, simulate, simulate_disturbed
from lpv_mpc_controller import core as C
from lpv_mpc_controller.core import ControllerCore
from av_foundation.references import Reference, ReferenceSample

LAST = 100  # the last 5 s at Ts = 0.05 s


class Straight(Reference):
    name, speed, t_end, sim_time = "straight", 15.0, 60.0, 20.0

    def _sample_inside(self, t):
        n = t.shape[0]
        return ReferenceSample(t, self.speed * t, np.zeros(n), np.zeros(n), np.full(n, self.speed), np.zeros(n))


class Circle(Reference):
    name, speed, radius, t_end, sim_time = "circle", 15.0, 100.0, 60.0, 25.0

    def _sample_inside(self, t):
        th = self.speed * t / self.radius
        n = t.shape[0]
        return ReferenceSample(t, self.radius * np.cos(th), self.radius * np.sin(th), th + math.pi / 2,
                               np.full(n, self.speed), np.full(n, self.speed / self.radius))


def error(ref, xs, ts):
    t = ts * np.arange(len(xs))[-LAST:]
    xs = xs[-LAST:]
    if isinstance(ref, Circle):
        return float(np.max(np.abs(np.hypot(xs[:, 4], xs[:, 5]) - ref.radius)))
    s = ref.sample(t)
    return float(np.max(np.hypot(xs[:, 4] - s.x, xs[:, 5] - s.y)))


NOISE_SD = np.array([0.05, 0.02, 0.002, 0.005, 0.02, 0.02])


def noisy_lane_change(cfg, seed=0):
    """(cross-track max, steering-rate RMS) on the own plant with noisy measured states."""
    from av_plant_sim.plants import make_plant
    from lpv_mpc_av.metrics import cross_track
    from av_foundation.references import make_reference
    ref = make_reference("lane_change")
    wp, steps = reference_waypoints(ref, ref.sim_time, cfg.mpc.ts_ns, cfg.mpc.horizon)
    plant = make_plant(P.PlantConfig(), cfg.vehicle, ref.initial_state())
    core = ControllerCore(cfg)
    rng = np.random.default_rng(seed)
    xs, us = [plant.state], []
    for k in range(steps):
        cmd = core.compute(k * cfg.mpc.ts_ns, plant.state + rng.normal(0.0, NOISE_SD), wp)
        us.append(cmd.u)
        xs.append(plant.step(cmd.u, cfg.mpc.ts))
    xs, us = np.array(xs), np.array(us)
    s = ref.sample(np.linspace(0.0, ref.t_end, 4001))
    ct = cross_track(xs[:, 4:6], np.column_stack([s.x, s.y]))
    rate = np.diff(np.concatenate([[0.0], us[:, 0]])) / cfg.mpc.ts
    return float(np.max(ct)), float(np.sqrt(np.mean(rate ** 2)))


def case(name, cfg):
    vp = cfg.vehicle
    if name.startswith("noisy states"):
        ct, rate = noisy_lane_change(cfg)
        return ct if "cross-track" in name else rate
    if name == "straight, rolling resistance x5":
        ref = Straight()
        r = simulate(ref, cfg, plant_vehicle=dataclasses.replace(vp, mu=0.1))
        return error(ref, r.states, cfg.mpc.ts)
    if name.startswith("circle, cornering stiffness"):
        f = 0.8 if "-20" in name else 1.2
        ref = Circle()
        r = simulate(ref, cfg, plant_vehicle=dataclasses.replace(vp, cornering_front=f * vp.cornering_front,
                                                                 cornering_rear=f * vp.cornering_rear))
        return error(ref, r.states, cfg.mpc.ts)
    dist = {"straight, yaw acceleration 1 rad/s^2": (Straight(), (0.0, 0.0, 1.0)),
            "straight, lateral acceleration 0.3 m/s^2": (Straight(), (0.0, 0.3, 0.0)),
            "circle, yaw acceleration 0.5 rad/s^2": (Circle(), (0.0, 0.0, 0.5))}[name]
    return error(dist[0], simulate_disturbed(dist[0], cfg, dist[1]), cfg.mpc.ts)


CASES = ("straight, rolling resistance x5", "straight, yaw acceleration 1 rad/s^2",
         "straight, lateral acceleration 0.3 m/s^2", "circle, cornering stiffness -20 %",
         "circle, cornering stiffness +20 %", "circle, yaw acceleration 0.5 rad/s^2",
         "noisy states, no mismatch, lane change: cross-track max", "noisy states, no mismatch, lane change: "
         "steering-rate RMS [rad/s]")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", default="0,0.2,0.5,1")
    ap.add_argument("--only", default="", help="run only the cases whose name contains this")
    args = ap.parse_args()
    gains = [float(g) for g in args.gains.split(",")]
    base = P.default_controller_config()
    shipped = C.DISTURBANCE_ROWS
    print("| case | " + " | ".join(f"g = {g:g} [m]" for g in gains) + " | with Vy', g = 0.5 [m] |")
    print("|---|" + "---:|" * (len(gains) + 1))
    for name in CASES:
        if args.only not in name:
            continue
        cells = []
        for g in gains:
            cells.append(case(name, base.replace(mpc=dataclasses.replace(base.mpc, disturbance_gain=g))))
        C.DISTURBANCE_ROWS = (0, 1, 3)
        try:
            cells.append(case(name, base.replace(mpc=dataclasses.replace(base.mpc, disturbance_gain=0.5))))
        finally:
            C.DISTURBANCE_ROWS = shipped
        print(f"| {name} | " + " | ".join(f"{v:.4f}" for v in cells) + " |", flush=True)


if __name__ == "__main__":
    main()
