"""The vehicle model's one definition and the plants built on it (docs/plants.md).

- model.py's derivations agree: the LPV form reproduces rhs exactly, the Jacobian equals central
  differences, the compiled and the array (numpy) versions of each function agree;
- every plant integrates and maps to our state consistently: the default plant is the compiled
  linear bicycle, Pacejka tyres equal linear tyres at small slip and saturate at large slip,
  CommonRoad ST in steady cornering equals the linear bicycle with its equivalent parameters,
  the (v, beta) / MB velocity mapping round-trips;
- the steering servo (first-order lag, rate limit) and the actuation delay behave as specified;
- ``lpv-mpc sim --plant cr-st --plant-params 2`` runs end to end, PSO evaluates on a plant in a
  process pool, bad plant parameters are refused with a reason.
"""
import dataclasses
import json
import math
import pickle

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from av_plant_sim.plants import (BicyclePlant, CommonRoadPlant, DelayedPlant, default_substeps, equivalent_vehicle,
                                 make_plant)
from av_foundation.model import rk4_step
from av_plant_sim.vehicle import Plant, PlantDomainError
from av_foundation.params import (PLANT_MODELS, ParameterError, PlantConfig, VehicleParams, plant_config,
                               thesis_preset)
from av_foundation import model
from av_foundation.linearisation import JAC_A, JAC_B, LPV_A, LPV_B

V = VehicleParams()
P = model.params_tuple(V)
X0 = [15.0, 0.0, 0.3, 0.0, 10.0, -5.0]


def points(n=100, seed=0):
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(1.0, 30.0, n), rng.uniform(-2.0, 2.0, n), rng.uniform(-7, 7, n),
                         rng.uniform(-0.5, 0.5, n), rng.uniform(-1e3, 1e3, n), rng.uniform(-1e3, 1e3, n)])
    u = np.column_stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-4.0, 1.0, n)])
    return x, u


# ------------------------------------------------------------------ the model's derivations
def test_lpv_entries_reproduce_rhs_exactly():
    """A(Vx, Vy, psi, delta) x + B(delta) u = f(x, u) from the compiled scalar functions."""
    x, u = points()
    for xi, ui in zip(x, u):
        vals = model.lpv(xi[0], xi[1], xi[2], ui[0], P, 1.0)
        A, B = np.zeros((6, 6)), np.zeros((6, 2))
        for (r, c), v in zip(LPV_A, vals[:11]):
            A[r, c] = v
        for (r, c), v in zip(LPV_B, vals[11:]):
            B[r, c] = v
        A[2, 3], B[0, 1] = 1.0, 1.0
        f = np.array(model.rhs(*xi[:4], *ui, P))
        assert np.allclose(A @ xi + B @ ui, f, rtol=1e-12, atol=1e-12)


def test_scaled_lpv_entries_are_h_times_the_entries():
    x, u = points(20, seed=5)
    for xi, ui in zip(x, u):
        one = np.array(model.lpv(xi[0], xi[1], xi[2], ui[0], P, 1.0))
        assert np.allclose(np.array(model.lpv(xi[0], xi[1], xi[2], ui[0], P, 0.05)), 0.05 * one,
                           rtol=1e-13, atol=1e-15)


def test_jacobian_entries_equal_central_differences():
    x, u = points(40, seed=1)
    for xi, ui in zip(x, u):
        vals = model.jacobian(xi[0], xi[1], xi[2], xi[3], ui[0], P)
        J, Ju = np.zeros((6, 6)), np.zeros((6, 2))
        for (r, c), v in zip(JAC_A, vals[:15]):
            J[r, c] = v
        for (r, c), v in zip(JAC_B, vals[15:]):
            Ju[r, c] = v
        J[2, 3], Ju[0, 1] = 1.0, 1.0
        f = lambda z, w: np.array(model.rhs(z[0], z[1], z[2], z[3], w[0], w[1], P))  # noqa: E731
        for j in range(4):  # X, Y do not enter f
            h = 1e-6 * max(1.0, abs(xi[j]))
            e = np.zeros(6)
            e[j] = h
            assert np.allclose(J[:, j], (f(xi + e, ui) - f(xi - e, ui)) / (2 * h), rtol=1e-6, atol=1e-6), j
        assert not J[:, 4:].any()
        for j in range(2):
            e = np.zeros(2)
            e[j] = 1e-7
            assert np.allclose(Ju[:, j], (f(xi, ui + e) - f(xi, ui - e)) / 2e-7, rtol=1e-6, atol=1e-6), j


def test_compiled_and_array_versions_agree():
    """The numpy reference path calls the same source on arrays: same numbers as the compiled scalars."""
    x, u = points(50, seed=2)
    cols = (x[:, 0], x[:, 1], x[:, 2], x[:, 3])
    pairs = [(model.rhs, cols + (u[:, 0], u[:, 1], P), lambda i: (*x[i, :4], *u[i], P)),
             (model.lpv, (x[:, 0], x[:, 1], x[:, 2], u[:, 0], P, 0.05), lambda i: (x[i, 0], x[i, 1], x[i, 2], u[i, 0], P, 0.05)),
             (model.heading, (x[:, 0], x[:, 1], x[:, 2]), lambda i: (x[i, 0], x[i, 1], x[i, 2])),
             (model.jacobian, cols + (u[:, 0], P), lambda i: (*x[i, :4], u[i, 0], P))]
    for fn, arr_args, scalar_args in pairs:
        arrays = np.array([np.broadcast_to(v, (50,)) for v in model.vectorised(fn)(*arr_args)])
        scalars = np.array([fn(*scalar_args(i)) for i in range(50)]).T
        assert np.allclose(arrays, scalars, rtol=1e-13, atol=1e-13), fn


def test_rk4_is_classical_rk4_of_rhs():
    x, u, h = (15.0, 0.3, 0.7, 0.05, 10.0, -5.0), (0.1, 0.5), 0.0125
    y = np.array(x)
    f = lambda z: np.array(model.rhs(z[0], z[1], z[2], z[3], u[0], u[1], P))  # noqa: E731
    for _ in range(4):
        k1 = f(y)
        k2 = f(y + h / 2 * k1)
        k3 = f(y + h / 2 * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert np.allclose(model.rk4(*x, *u, 0.05, 4, P), y, rtol=1e-14, atol=1e-12)


# ------------------------------------------------------------------ plants
def drive(plant, n=200, dt=0.05, steer=0.02, accel=0.2):
    xs = []
    for k in range(n):
        xs.append(plant.step([steer * math.sin(0.4 * k * dt), accel * math.cos(0.3 * k * dt)], dt))
    return np.array(xs)


def test_default_plant_is_the_compiled_linear_bicycle():
    p = make_plant(None, V, X0)
    assert type(p) is Plant and make_plant(PlantConfig(), V, X0, substeps=4).substeps == 4
    ref = Plant(V, X0, substeps=4)
    a, b = drive(p), drive(ref)
    assert np.array_equal(a, b)
    x = tuple(X0)
    for k in range(5):
        x = rk4_step(x, [0.01, 0.1], 0.05, V, 4)
    q = Plant(V, X0)
    for k in range(5):
        q.step([0.01, 0.1], 0.05)
    assert q.x == x


def test_generic_integrator_equals_the_compiled_one_for_the_linear_bicycle():
    a = drive(BicyclePlant(V, X0, substeps=4))
    b = drive(Plant(V, X0, substeps=4))
    assert np.allclose(a, b, rtol=0, atol=1e-9)


def test_pacejka_equals_linear_at_small_slip_and_saturates_at_large_slip():
    cfg = plant_config("pacejka")
    lin, pac = Plant(V, X0), make_plant(cfg, V, X0)
    a, b = drive(lin, steer=0.002), drive(pac, steer=0.002)
    assert np.max(np.abs(a[:, :4] - b[:, :4])) < 1e-4 * np.max(np.abs(a[:, :4]))
    # large steering: the linear tyre force grows without bound, the magic formula stops at D
    pac = make_plant(cfg.replace(friction=0.3, pacejka_c=2.0, pacejka_e=1.0), V, X0)
    alpha = np.linspace(0.0, 1.0, 101)
    fy = np.array([pac.pacejka(al, pac.b_front, pac.d_front) for al in alpha])
    assert np.max(np.abs(fy)) <= pac.d_front * (1 + 1e-12)
    assert pac.d_front == pytest.approx(0.3 * V.mass * V.g * V.lr / (V.lf + V.lr))
    assert pac.pacejka(1e-6, pac.b_front, pac.d_front) / 1e-6 == pytest.approx(V.cornering_front, rel=1e-6)
    lin = Plant(V, X0)
    for k in range(120):  # 6 s of 0.2 rad steering: steady cornering
        lin.step([0.2, V.mu * V.g], 0.05)
        pac.step([0.2, V.mu * V.g], 0.05)
    # lateral acceleration r Vx: the magic formula's is bounded by friction * g, the linear tyres' is not
    assert abs(pac.x[3] * pac.x[0]) < 0.3 * V.g * 1.05
    assert abs(lin.x[3] * lin.x[0]) > 1.3 * 0.3 * V.g


@pytest.mark.parametrize("kind", ["st", "std", "mb"])
@pytest.mark.parametrize("vset", [1, 2, 3])
def test_commonroad_state_mapping_round_trips(kind, vset):
    x0 = [14.0, 0.4, -0.7, 0.05, 3.0, 4.0]
    p = make_plant(plant_config(f"cr-{kind}", str(vset)), V, x0)
    assert isinstance(p, CommonRoadPlant) and p.p.m > 0
    assert np.allclose(p.x, x0, rtol=0, atol=1e-12)
    if kind == "mb":
        assert p.z[3] == pytest.approx(14.0) and p.z[10] == pytest.approx(0.4)   # body-frame velocities
    else:
        assert p.z[3] == pytest.approx(math.hypot(14.0, 0.4)) and p.z[6] == pytest.approx(math.atan2(0.4, 14.0))
    xs = drive(p, n=40)
    assert np.all(np.isfinite(xs)) and xs[-1, 0] > 10.0
    # position rate = the mapped velocities rotated by the yaw (the mapping is at the point the
    # positions are of)
    z = list(p.z)
    f = p._deriv(z, 0.0, 0.0)
    vx, vy, psi = p.x[0], p.x[1], p.x[2]
    assert f[0] == pytest.approx(vx * math.cos(psi) - vy * math.sin(psi), abs=1e-9)
    assert f[1] == pytest.approx(vx * math.sin(psi) + vy * math.cos(psi), abs=1e-9)


@pytest.mark.parametrize("vset", [1, 2, 3])
def test_commonroad_st_steady_cornering_equals_the_equivalent_linear_bicycle(vset):
    """Small steering, no acceleration: ST (exact slip angles, speed v) and our bicycle with the
    set's equivalent linear-tyre parameters reach the same yaw rate and side slip."""
    cfg = plant_config("cr-st", str(vset))
    eq = equivalent_vehicle(cfg, V)
    cr, lin = make_plant(cfg, V, X0), Plant(eq, X0, substeps=8)
    for _ in range(120):  # 6 s: steady state
        cr.step([0.01, 0.0], 0.05)
        lin.step([0.01, 0.0], 0.05)
    assert cr.steering == pytest.approx(0.01, abs=1e-9)  # the servo has settled on the command
    r_cr, r_lin = cr.x[3], lin.x[3]
    assert r_cr == pytest.approx(r_lin, rel=0.01)
    assert cr.x[1] == pytest.approx(lin.x[1], rel=0.02, abs=1e-4)
    # and the bicycle's own steady-state formula: r = v delta / (L + K v^2)
    L = eq.lf + eq.lr
    K = eq.mass * (eq.lr * eq.cornering_rear - eq.lf * eq.cornering_front) / (eq.cornering_front * eq.cornering_rear * L)
    v = math.hypot(cr.x[0], cr.x[1])
    assert r_cr == pytest.approx(v * 0.01 / (L + K * v * v), rel=0.01)


def test_equivalent_vehicle_of_the_bmw():
    eq = equivalent_vehicle(plant_config("cr-st", "2"), V)
    assert (eq.mass, eq.lf, eq.lr, eq.mu) == pytest.approx((1093.2952, 1.1562, 1.4227, 0.0), abs=1e-3)
    assert eq.cornering_front == pytest.approx(21.92 * 1093.2952 * 9.81 * 1.4227 / 2.5789, rel=1e-3)
    assert equivalent_vehicle(plant_config("pacejka"), V) is V


def test_commonroad_default_substeps_are_accurate():
    """The shipped substeps against a 4x finer integration over 10 s of tracking-like inputs."""
    for name in ("cr-st", "cr-std", "cr-mb"):
        cfg = plant_config(name, "2")
        n = default_substeps(cfg)
        a = drive(make_plant(cfg, V, X0), n=200)
        b = drive(make_plant(cfg.replace(substeps=4 * n), V, X0), n=200)
        err = float(np.max(np.hypot(a[:, 4] - b[:, 4], a[:, 5] - b[:, 5])))
        assert err < 5e-3, (name, err)


def test_plant_domain_and_bad_input():
    cfg = plant_config("cr-st", "1")
    with pytest.raises(PlantDomainError, match="singular"):
        make_plant(cfg, V, [0.2, 0, 0, 0, 0, 0])
    p = make_plant(cfg, V, [2.0, 0, 0, 0, 0, 0])
    with pytest.raises(PlantDomainError):
        for _ in range(200):
            p.step([0.0, -4.0], 0.05)
    with pytest.raises(ValueError, match="not finite"):
        make_plant(cfg, V, X0).step([math.nan, 0.0], 0.05)
    with pytest.raises(ValueError, match="6 entries"):
        make_plant(cfg, V, [1.0, 2.0])
    # reset starts again, servo included
    p = make_plant(cfg, V, X0)
    first = drive(p, n=20)
    p.reset(X0)
    assert p.steering == 0.0 and np.array_equal(drive(p, n=20), first)


# ------------------------------------------------------------------ servo and delay
def test_servo_first_order_step_response():
    tau = 0.1
    p = make_plant(PlantConfig(model="linear", servo_tau=tau, substeps=20), V, X0)
    t = 0.0
    for k in range(1, 31):
        p.step([0.02, 0.2], 0.01)
        t = k * 0.01
        assert p.steering == pytest.approx(0.02 * (1 - math.exp(-t / tau)), rel=1e-6), t
    assert len(p.z) == 7 and p.x == tuple(p.z[:6])


def test_servo_rate_limit():
    rate = 0.1
    p = make_plant(PlantConfig(model="pacejka", servo_tau=0.02, servo_rate=rate, substeps=10), V, X0)
    for k in range(1, 21):
        p.step([0.2, 0.2], 0.05)
        assert p.steering == pytest.approx(rate * 0.05 * k, rel=1e-9)  # (0.2 - delta) / tau > rate all along
    p = make_plant(plant_config("cr-st", "2").replace(servo_tau=0.001), V, X0)
    p.step([0.3, 0.0], 0.5)
    assert p.steering == pytest.approx(0.4 * 0.5, rel=1e-6)  # the BMW's own steering-velocity limit, 0.4 rad/s


class LoggingPlant(Plant):
    """The linear plant, logging the (command, duration) of every integration it is asked for."""

    def __init__(self, *a, **k):
        self.log = []
        super().__init__(*a, **k)

    def step(self, u, dt):
        self.log.append((tuple(u), dt))
        return super().step(u, dt)


def test_delay_multiple_of_dt_shifts_commands_exactly():
    cmds = [(0.01 * math.sin(0.3 * k), 0.2 + 0.01 * k) for k in range(30)]
    delayed = make_plant(PlantConfig(delay=0.1), V, X0)
    assert isinstance(delayed, DelayedPlant)
    ref = Plant(V, X0)
    for k, u in enumerate(cmds):
        a = delayed.step(u, 0.05)
        b = ref.step(cmds[max(0, k - 2)], 0.05)   # two steps later; the first command held before
        assert np.array_equal(a, b), k
    assert delayed.x == ref.x


def test_delay_not_a_multiple_of_dt_switches_mid_step():
    inner = LoggingPlant(V, X0)
    p = DelayedPlant(inner, 0.03)
    p.step((0.0, 0.1), 0.05)
    p.step((0.01, 0.2), 0.05)
    p.step((0.02, 0.3), 0.05)
    log = [(u, round(dt, 12)) for u, dt in inner.log]
    assert log == [((0.0, 0.1), 0.03), ((0.0, 0.1), 0.02), ((0.0, 0.1), 0.03), ((0.01, 0.2), 0.02),
                   ((0.01, 0.2), 0.03), ((0.02, 0.3), 0.02)]
    p.reset(X0)
    assert p.t_ns == 0 and not p.queue and p.x == tuple(X0)


# ------------------------------------------------------------------ parameters
def test_plant_config_sources(tmp_path):
    assert plant_config() == PlantConfig()
    st2 = plant_config("cr-st", "2")
    assert (st2.model, st2.vehicle_set, st2.servo_tau, st2.substeps) == ("cr-st", 2, 0.05, 8)
    assert plant_config("cr-mb", "vw_vanagon").vehicle_set == 3
    assert plant_config("pacejka", "snow").friction == 0.3
    f = tmp_path / "mine.yaml"
    f.write_text(yaml.safe_dump({"plant": {"ros__parameters": {"model": "cr-std", "vehicle_set": 1, "delay": 0.1}}}))
    c = plant_config(None, str(f))
    assert (c.model, c.vehicle_set, c.delay, c.substeps) == ("cr-std", 1, 0.1, 16)  # the rest from cr-std.yaml
    f.write_text(yaml.safe_dump({"servo_tau": 0.2}))
    assert plant_config("linear", str(f)).servo_tau == 0.2
    for model_name, spec, match in [("cr-st", None, None), ("linear", "2", "CommonRoad parameter set"),
                                    ("cr-st", "wet", "Pacejka surface"), ("pacejka", "nope", "not a YAML file")]:
        if match is None:
            continue
        with pytest.raises(ParameterError, match=match):
            plant_config(model_name, spec)
    with pytest.raises(ParameterError, match="servo_tau > 0"):
        PlantConfig(model="cr-st")
    with pytest.raises(ParameterError, match="servo_rate needs a servo"):
        PlantConfig(servo_rate=1.0)
    with pytest.raises(ParameterError, match="delay"):
        PlantConfig(delay=-1.0)
    with pytest.raises(ParameterError, match="not one of"):
        PlantConfig(model="bike")
    f.write_text(yaml.safe_dump({"servo_tau": 0.1, "mass": 3}))
    with pytest.raises(ParameterError, match="unknown plant parameter"):
        plant_config(None, str(f))
    with pytest.raises(ParameterError, match="names model"):
        f.write_text(yaml.safe_dump({"model": "cr-st"}))
        plant_config("pacejka", str(f))


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.sampled_from(sorted({f.name for f in dataclasses.fields(PlantConfig)} | {"x", "mass"})),
                       st.one_of(st.none(), st.booleans(), st.integers(-5, 20), st.floats(allow_nan=True),
                                 st.text(max_size=8), st.sampled_from(PLANT_MODELS)), max_size=5)
       | st.binary(max_size=60).map(lambda b: b.decode("latin-1")))
def test_any_plant_file_gives_a_config_or_a_parameter_error(tmp_path_factory, content):
    f = tmp_path_factory.mktemp("pf") / "p.yaml"
    f.write_text(content if isinstance(content, str) else yaml.safe_dump(content))
    try:
        c = plant_config(None, str(f))
    except ParameterError:
        return
    assert isinstance(c, PlantConfig) and c.model in PLANT_MODELS


# ------------------------------------------------------------------ closed loop, CLI, PSO
def test_sim_cli_runs_on_commonroad_st(tmp_path, capsys):
    from lpv_mpc_av.cli import main
    assert main(["sim", "--scenario", "u_shape", "--plant", "cr-st", "--plant-params", "2", "--duration", "8",
                 "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["plant"].startswith("cr-st 2 (BMW 320i)") and m["plant_config"]["servo_tau"] == 0.05
    assert m["duration_s"] == pytest.approx(8.0) and math.isfinite(m["cross_track_max_m"])
    assert "cr-st 2 (BMW 320i)" in capsys.readouterr().out
    assert main(["sim", "--plant", "linear", "--plant-params", "2", "--out", str(tmp_path)]) == 2


def test_simulate_default_plant_unchanged_and_plants_differ():
    from lpv_mpc_av.sim import simulate
    from av_foundation.references import make_reference
    ref = make_reference("u_shape")
    cfg = thesis_preset("u_shape", "lpv")
    a = simulate(ref, cfg, duration=6.0)
    b = simulate(ref, cfg, duration=6.0, plant=PlantConfig())
    assert np.array_equal(a.states, b.states) and a.metrics["plant"] == "linear"
    c = simulate(ref, cfg, duration=6.0, plant=plant_config("cr-st", "2"))
    assert not c.aborted and not np.allclose(c.states, a.states)


def test_pso_objective_on_a_plant_pickles_and_runs_in_a_process_pool():
    from lpv_mpc_av.parallel import ProcessPoolEvaluator
    from av_foundation.params import THESIS_WEIGHTS
    from lpv_mpc_av.tune import ClosedLoopFitness
    obj = ClosedLoopFitness("ramp", thesis_preset("ramp", "lpv"), duration=3.0, plant=plant_config("cr-st", "2"))
    assert pickle.loads(pickle.dumps(obj)) == obj
    X = np.array([THESIS_WEIGHTS["ramp"].vector(), THESIS_WEIGHTS["u_shape"].vector()])
    with ProcessPoolEvaluator(2) as ev:
        f = ev(obj, X)
    assert ev.n_failures == 0 and np.allclose(f, [obj(x) for x in X], rtol=0, atol=0)
    linear = ClosedLoopFitness("ramp", thesis_preset("ramp", "lpv"), duration=3.0)
    assert obj(X[1]) != linear(X[1])


def test_short_steps_take_proportionally_fewer_substeps():
    """The ODE plants' substeps count per 0.05 s: ten 5 ms steps (the real-time node's) integrate
    like one 50 ms step, and a step never takes less than one RK4 step."""
    cfg = plant_config("cr-st", "2")
    a, b = make_plant(cfg, V, X0), make_plant(cfg, V, X0)
    for k in range(40):
        u = [0.01 * math.sin(0.2 * k), 0.1]
        a.step(u, 0.05)
        for _ in range(10):
            b.step(u, 0.005)
    assert np.allclose(a.x, b.x, rtol=0, atol=1e-5)
    c = make_plant(cfg.replace(substeps=1), V, X0)
    c.step([0.0, 0.0], 1e-4)
    assert c.x != tuple(X0)
