"""Robust PSO: plant ensembles (--plants SPEC), plant-only parameter scaling, the robust fitness,
per-(particle, plant) tasks with the row-order determinism of every evaluator (serial, process pool,
Dask LocalCluster), fingerprints and the initial swarm."""
import argparse
import dataclasses
import json
import math
import re

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from av_plant_sim.plants import commonroad_parameters, equivalent_vehicle, make_plant
from lpv_mpc_av import cli
from lpv_mpc_av.ensemble import latin_hypercube, parse_ensemble
from lpv_mpc_av.parallel import PartedObjective, ProcessPoolEvaluator, SerialEvaluator
from av_foundation.params import ParameterError, PlantConfig, VehicleParams, load_weights, plant_config
from lpv_mpc_av.pso import ParticleSwarm
from lpv_mpc_av.tune import (LOWER, UPPER, RobustFitness, configure_parser, objective_of,
                             robust_cost, tune)

SPEC = "linear;cr-st:1,2;linear:mass=0.8..1.2,cornering=0.8..1.2,servo_tau=0..0.1,delay=0..0.1;samples=4;seed=1"
V = VehicleParams()
X0 = (15.0, 0.0, 0.0, 0.0, 0.0, 0.0)


# ------------------------------------------------------------------ ensembles
def test_compact_spec_members_are_deterministic_and_stratified():
    e = parse_ensemble(SPEC)
    assert len(e.members) == 1 + 2 + 4
    assert e.members[0] == PlantConfig()  # the nominal plant: the controller's own model
    assert [(m.model, m.vehicle_set, m.servo_tau) for m in e.members[1:3]] == [("cr-st", 1, 0.05), ("cr-st", 2, 0.05)]
    sampled = e.members[3:]
    assert parse_ensemble(SPEC) == e  # the same spec, the same members
    assert parse_ensemble(SPEC.replace("seed=1", "seed=2")).members[3:] != sampled
    for key, lo, hi in (("mass_scale", 0.8, 1.2), ("cornering_scale", 0.8, 1.2), ("servo_tau", 0, 0.1),
                        ("delay", 0, 0.1)):
        v = np.array([getattr(m, key) for m in sampled])
        strata = np.floor((v - lo) / (hi - lo) * 4).astype(int)
        assert sorted(strata) == [0, 1, 2, 3], key  # Latin hypercube: one point per stratum
    assert all(m.model == "linear" and m.inertia_scale == 1.0 for m in sampled)


def test_latin_hypercube_has_one_point_per_stratum():
    u = latin_hypercube(7, 3, np.random.Generator(np.random.PCG64(5)))
    assert u.shape == (7, 3) and np.all((u >= 0) & (u < 1))
    for k in range(3):
        assert sorted(np.floor(u[:, k] * 7).astype(int)) == list(range(7))


def test_yaml_spec_gives_the_compact_members(tmp_path):
    f = tmp_path / "ens.yaml"
    f.write_text(yaml.safe_dump({"samples": 4, "seed": 1, "plants": [
        "linear", {"model": "cr-st", "sets": [1, "bmw_320i"]},
        {"model": "linear", "mass": [0.8, 1.2], "cornering": "0.8..1.2", "servo_tau": [0, 0.1], "delay": [0, 0.1]}]}))
    assert parse_ensemble(str(f)).members == parse_ensemble(SPEC).members


def test_fixed_values_sets_and_per_group_samples():
    e = parse_ensemble("pacejka:snow,friction=0.5;cr-std:1,3,friction=0.6..1.0,samples=2")
    assert e.members[0].model == "pacejka" and e.members[0].friction == 0.5 and e.members[0].pacejka_c == 2.0
    std = e.members[1:]
    assert [m.vehicle_set for m in std] == [1, 1, 3, 3]
    assert [m.friction for m in std[:2]] == [m.friction for m in std[2:]]  # the same samples per set
    assert all(0.6 <= m.friction <= 1.0 for m in std)


@pytest.mark.parametrize("spec, match", [
    ("", "needs a SPEC"),
    ("foo", "unknown plant model 'foo'"),
    ("linear:bogus=1", "unknown key 'bogus'"),
    ("linear:mass=1.2..0.8", "low > high"),
    ("linear:mass=0.8..x", "not a number"),
    ("linear:mass=0..1", "outside"),
    ("linear:delay=0..20", "outside"),
    ("linear:friction=0.6..1.0", "tyres are linear"),
    ("cr-st:2,friction=0.8", "tyres are linear"),
    ("cr-mb:mass=0.9", "not available for cr-mb"),
    ("cr-st:4", "not a CommonRoad parameter set"),
    ("linear:2", "no parameter sets"),
    ("linear:vehicle_set=2", "give the model as the group's name"),
    ("linear:mass=1,mass=2", "given twice"),
    ("linear;samples=0", "must be >= 1"),
    ("linear;seed=x", "must be an integer"),
    ("linear;colour=red", "an option is samples=N or seed=N"),
    ("linear:substeps=0..4", "fixed value"),
    ("missing.yaml", "no such file"),
])
def test_bad_specs_are_refused_with_a_reason(spec, match):
    with pytest.raises(ParameterError, match=match):
        parse_ensemble(spec)


@pytest.mark.parametrize("doc, match", [
    ("plants: []", "non-empty list"),
    ("[1, 2]", "a 'plants' list"),
    ("plants: [{set: 2}]", "with 'model'"),
    ("plants: [linear]\nextra: 1", "unknown key"),
    ("plants: [{model: cr-st, sets: [7]}]", "not a CommonRoad parameter set"),
    ("plants: ['linear;cr-st']", "one group"),
    ("plants: [linear]\nsamples: true", "must be an integer"),
])
def test_bad_yaml_specs_are_refused(tmp_path, doc, match):
    f = tmp_path / "e.yaml"
    f.write_text(doc)
    with pytest.raises(ParameterError, match=match):
        parse_ensemble(str(f))


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=80), st.text(alphabet="linearcst-:;,=.0123456789 massdelayservo", max_size=60)))
def test_any_text_is_an_ensemble_or_a_parameter_error(text):
    try:
        e = parse_ensemble(text)
    except ParameterError:
        return
    assert all(isinstance(m, PlantConfig) for m in e.members) and e.members


# ------------------------------------------------------------------ plant scaling
def _run(plant, steps=40):
    out = []
    for k in range(steps):
        out.append(plant.step((0.05 * math.sin(0.3 * k), 0.2), 0.05))
    return np.array(out)


def test_scaling_changes_the_plant_only_as_its_own_vehicle():
    cfg = PlantConfig(mass_scale=1.2, inertia_scale=0.9, cornering_scale=0.8)
    assert not cfg.is_default and "mass x1.2" in cfg.label()
    scaled = VehicleParams(mass=V.mass * 1.2, inertia_z=V.inertia_z * 0.9, cornering_front=V.cornering_front * 0.8,
                           cornering_rear=V.cornering_rear * 0.8)
    a = _run(make_plant(cfg, V, X0))
    assert np.array_equal(a, _run(make_plant(PlantConfig(), scaled, X0)))
    assert not np.allclose(a, _run(make_plant(PlantConfig(), V, X0)))
    assert equivalent_vehicle(cfg, V) == scaled  # --vehicle-from-plant sees the scaled plant
    # with a servo (the Python bicycle) the same vehicle is scaled
    b = _run(make_plant(cfg.replace(servo_tau=0.05), V, X0))
    assert np.array_equal(b, _run(make_plant(PlantConfig(servo_tau=0.05), scaled, X0)))


def test_commonroad_scaling_and_friction():
    p0 = commonroad_parameters(2)
    cfg = plant_config("cr-std", "2").replace(mass_scale=1.1, inertia_scale=1.2, cornering_scale=0.9, friction=0.7)
    p = commonroad_parameters(2, cfg)
    assert (p.m, p.I_z) == (p0.m * 1.1, p0.I_z * 1.2)
    assert (p.tire.p_ky1, p.tire.p_dy1, p.tire.p_dx1) == (p0.tire.p_ky1 * 0.9, p0.tire.p_dy1 * 0.7,
                                                          p0.tire.p_dx1 * 0.7)
    assert commonroad_parameters(2).m == p0.m  # a fresh object each time: nothing leaks between plants
    # ST's tyre forces scale with the axle load: mass and inertia scaled together leave it unchanged
    st = plant_config("cr-st", "2")
    same = _run(make_plant(st.replace(mass_scale=1.2, inertia_scale=1.2), V, X0), 20)
    assert np.allclose(same, _run(make_plant(st, V, X0), 20), rtol=1e-9, atol=1e-9)
    other = _run(make_plant(st.replace(cornering_scale=0.8), V, X0), 20)
    assert not np.allclose(other, same)
    eq = equivalent_vehicle(st.replace(cornering_scale=0.8, mass_scale=1.1), V)
    eq0 = equivalent_vehicle(st, V)
    assert eq.mass == pytest.approx(eq0.mass * 1.1) and eq.cornering_front == pytest.approx(eq0.cornering_front * 0.88)


def test_scaling_that_cannot_apply_is_refused():
    with pytest.raises(ParameterError, match="tyres are linear"):
        PlantConfig(friction=0.8)
    with pytest.raises(ParameterError, match="not available for cr-mb"):
        plant_config("cr-mb").replace(inertia_scale=1.1)
    with pytest.raises(ParameterError, match="outside"):
        PlantConfig(mass_scale=0.0)


# ------------------------------------------------------------------ fitness and tasks
def test_robust_cost():
    c = [1.0, 2.0, 6.0, 3.0]
    assert robust_cost(c) == 3.0 + 6.0
    assert robust_cost(c, kappa=0.5) == 3.0 + 3.0
    assert robust_cost(c, tail_fraction=0.5) == 3.0 + 4.5  # the worst two
    assert robust_cost(c, tail_fraction=1.0) == 6.0
    assert robust_cost([2.0], kappa=1.0) == 4.0


@dataclasses.dataclass(frozen=True)
class Toy(PartedObjective):
    """Part j of x: a different function per part; part 2 fails where x[0] > 0.5."""
    n_parts: int = 3

    def evaluate_part(self, j, x):
        if j == 2 and x[0] > 0.5:
            raise RuntimeError("diverged")
        return float(np.sum((np.asarray(x) - j) ** 2) + j)

    def combine(self, values):
        return robust_cost(values)


def test_parted_objective_rows_in_order_for_any_evaluator():
    X = np.random.default_rng(3).uniform(-1, 1, size=(7, 2))
    direct = []
    for x in X:
        try:
            direct.append(Toy()(x))
        except RuntimeError:
            direct.append(None)
    with SerialEvaluator(penalty=1e3) as ev:
        serial = ev(Toy(), X)
    assert ev.n_evals == 7 * 3 and ev.n_failures == sum(v is None for v in direct) > 0
    for x, v, d in zip(X, serial, direct):
        if d is None:  # the failing part gets the penalty, the row the combination of its parts
            parts = [float(np.sum((x - j) ** 2) + j) for j in range(2)] + [1e3]
            assert v == robust_cost(parts)
        else:
            assert v == d
    for chunks in (1, 5):
        with ProcessPoolEvaluator(2, penalty=1e3, chunks_per_worker=chunks) as ev:
            assert np.array_equal(ev(Toy(), X), serial)


def args_for(tmp_path, *extra):
    p = argparse.ArgumentParser()
    configure_parser(p)
    return p.parse_args(["--scenario", "parabola", "--plants", "linear;linear:servo=0.05", "--swarm", "3",
                         "--generations", "2", "--duration", "2", "--out", str(tmp_path), "--no-progress", *extra])


def comparable(res):
    return res.x.tobytes(), res.f, res.n_evals, [{k: v for k, v in r.items() if k != "elapsed_s"} for r in res.history]


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return tune(args_for(out, "--workers", "1"), progress=False)


def test_robust_objective_scores_every_plant(serial_run):
    result, best, check, out, _ = serial_run
    obj, preset, _ = objective_of(args_for(out))
    assert isinstance(obj, RobustFitness) and obj.n_parts == 2 and preset == "thesis"
    assert [p["plant"] for p in check["parts"]] == ["linear", "linear [servo 0.05 s]"]
    costs = [p["fitness"] for p in check["parts"]]
    assert check["fitness"] == result.f == robust_cost(costs) and costs[0] != costs[1]
    ck = json.loads((out / "state.json").read_text())
    members = ck["fingerprint"]["problem"]["plants"]
    assert [m["servo_tau"] for m in members] == [0.0, 0.05]  # the ensemble is in the fingerprint
    assert ck["fingerprint"]["problem"]["robust"]["kappa"] == 1.0
    listed = yaml.safe_load((out / "plants.yaml").read_text())
    assert [m["label"] for m in listed["members"]] == ["linear", "linear [servo 0.05 s]"]
    assert np.array_equal(load_weights(str(out / "weights.yaml")).vector(), result.x)


def test_process_pool_gives_the_serial_result(tmp_path, serial_run):
    pool, *_ = tune(args_for(tmp_path, "--workers", "2"), progress=False)
    assert comparable(pool) == comparable(serial_run[0])


def test_dask_local_cluster_gives_the_serial_result(tmp_path, serial_run):
    distributed = pytest.importorskip("distributed", reason="dask extra not installed")
    with distributed.LocalCluster(host="127.0.0.1", n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        res, *_ = tune(args_for(tmp_path, "--dask", cluster.scheduler_address), progress=False)
    assert comparable(res) == comparable(serial_run[0])


def test_resume_refuses_another_ensemble(tmp_path, serial_run):
    out = serial_run[3]
    rc = cli.main(["tune", "--scenario", "parabola", "--plants", "linear;linear:servo=0.06", "--swarm", "3",
                   "--generations", "3", "--duration", "2", "--resume", str(out), "--no-progress", "--workers", "1"])
    assert rc == 2


def test_crosstrack_and_steering_rate_weights_add_their_integrals(tmp_path, serial_run, capsys):
    """--crosstrack-weight W: every run's cost is the thesis fitness + W x the trapezoidal integral of
    the cross-track error, from the run's own states (computed here independently);
    --steering-rate-weight W2 adds W2 x the integral of the squared commanded steering rate."""
    from lpv_mpc_av import metrics as M
    from lpv_mpc_av.sim import simulate
    from lpv_mpc_av.tune import ClosedLoopFitness
    from av_foundation.references import make_reference
    obj, _, _ = objective_of(args_for(tmp_path, "--crosstrack-weight", "7.5"))
    assert obj.crosstrack_weight == 7.5 and all(obj.member(j).crosstrack_weight == 7.5 for j in range(obj.n_parts))
    x = np.array([3.0, 0.5, 1.0, 0.1, 10.0, 10.0, 0.5, 0.5])
    plant = obj.plants[1]
    fit = ClosedLoopFitness("parabola", obj.base, duration=2.0, plant=plant)
    r = simulate(make_reference("parabola"), obj.base.replace(weights=load_weights(str(_write_w(tmp_path, x)))),
                 duration=2.0, plant=plant, abort_error_m=25.0)
    ref = make_reference("parabola")
    s = ref.sample(np.linspace(0.0, ref.t_end, int(ref.t_end / 0.01) + 1))
    ct = M.cross_track(r.states[:, 4:6], np.column_stack([s.x, s.y]))
    integral = float(np.sum(0.5 * (ct[1:] + ct[:-1]) * np.diff(r.t)))
    assert integral > 1e-4  # the servo plant leaves a lateral error to price
    plain = fit(x)
    weighted = dataclasses.replace(fit, crosstrack_weight=7.5)(x)
    assert plain == pytest.approx(r.metrics["fitness"], rel=1e-12)
    assert weighted == pytest.approx(plain + 7.5 * integral, rel=1e-9)
    # --steering-rate-weight: + W x integral of the squared commanded steering rate
    rate = np.diff(r.inputs[:, 0]) / 0.05
    assert np.sum(rate ** 2) > 0
    assert r.metrics["steering_rate_rms_rad_s"] == pytest.approx(np.sqrt(np.mean(rate ** 2)), rel=1e-9)
    both = dataclasses.replace(fit, crosstrack_weight=7.5, steering_rate_weight=40.0)(x)
    assert both == pytest.approx(weighted + 40.0 * np.sum(rate ** 2) * 0.05, rel=1e-9)
    obj2, _, _ = objective_of(args_for(tmp_path, "--steering-rate-weight", "40"))
    assert obj2.steering_rate_weight == 40.0 and obj2.member(0).steering_rate_weight == 40.0
    # refused when negative or not finite; part of the checkpoint: a resume with another weight is refused
    for bad in ("-1", "nan", "inf"):
        for option in ("--crosstrack-weight", "--steering-rate-weight"):
            with pytest.raises(ParameterError, match=option):
                objective_of(args_for(tmp_path, option, bad))
    rc = cli.main(["tune", "--scenario", "parabola", "--plants", "linear;linear:servo=0.05", "--swarm", "3",
                   "--generations", "3", "--duration", "2", "--resume", str(serial_run[3]), "--no-progress",
                   "--workers", "1", "--crosstrack-weight", "2"])
    assert rc == 2 and "different problem (differs in: problem)" in capsys.readouterr().err


def test_bounds_replace_the_thesis_bounds_of_one_weight(tmp_path):
    from lpv_mpc_av.tune import initial_swarm, pso_bounds
    lo, hi = pso_bounds(["r_delta=0..3000", "q_Y=1..20"])
    k, j = 6, 5
    assert (lo[k], hi[k], lo[j], hi[j]) == (0.0, 3000.0, 1.0, 20.0)
    assert [v for i, v in enumerate(hi) if i not in (k, j)] == [v for i, v in enumerate(UPPER) if i not in (k, j)]
    assert pso_bounds([]) == (LOWER, UPPER)
    for bad, match in [("r_x=0..1", "NAME=LOW..HIGH"), ("r_delta=0-1", "NAME=LOW..HIGH"), ("r_delta=a..1", "numbers"),
                       ("r_delta=2..1", "0 <= LOW < HIGH"), ("r_delta=-1..1", "0 <= LOW < HIGH"),
                       ("r_delta=0..inf", "finite")]:
        with pytest.raises(ParameterError, match=match):
            pso_bounds([bad])
    with pytest.raises(ParameterError, match="twice"):
        pso_bounds(["r_delta=0..2", "r_delta=0..3"])
    # an initial particle outside the thesis's bounds is taken inside the widened ones
    f = _write_w(tmp_path, np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1000.0, 1.0]))
    with pytest.raises(ParameterError, match="r_delta outside the PSO bounds"):
        initial_swarm(args_for(tmp_path, "--initial", str(f)), None)
    assert initial_swarm(args_for(tmp_path, "--initial", str(f), "--bounds", "r_delta=0..3000"), None)[0][6] == 1000.0


def test_a_tune_stays_inside_widened_bounds_and_resume_checks_them(tmp_path):
    out = tmp_path / "wide"
    res, best, *_ = tune(args_for(out, "--workers", "1", "--bounds", "r_delta=500..3000"), progress=False)
    assert 500.0 <= best.r[0] <= 3000.0
    ck = json.loads((out / "state.json").read_text())
    assert ck["fingerprint"]["problem"]["bounds"]["upper"][6] == 3000.0
    rc = cli.main(["tune", "--scenario", "parabola", "--plants", "linear;linear:servo=0.05", "--swarm", "3",
                   "--generations", "3", "--duration", "2", "--resume", str(out), "--no-progress", "--workers", "1",
                   "--bounds", "r_delta=0..3000"])
    assert rc == 2


def _write_w(tmp_path, x):
    from av_foundation.params import Weights
    from lpv_mpc_av.tune import weights_yaml
    f = tmp_path / "w.yaml"
    f.write_text(weights_yaml(Weights.from_vector(x)))
    return f


def test_plants_and_single_plant_options_exclude_each_other(tmp_path, capsys):
    rc = cli.main(["tune", "--scenario", "parabola", "--plants", "linear", "--plant", "cr-st", "--swarm", "3",
                   "--generations", "1", "--duration", "1", "--out", str(tmp_path), "--no-progress"])
    assert rc == 2 and "--plants replaces --plant" in capsys.readouterr().err


# ------------------------------------------------------------------ initial swarm
def test_initial_swarm_replaces_the_first_positions_only():
    lb, ub = np.array(LOWER), np.array(UPPER)
    a = ParticleSwarm(lb, ub, swarm_size=5, seed=3)
    init = [list(np.full(8, 0.5)), list(np.full(8, 0.25))]
    b = ParticleSwarm(lb, ub, swarm_size=5, seed=3, initial_swarm=init)
    assert np.array_equal(b.x[:2], np.array(init)) and np.array_equal(b.x[2:], a.x[2:])
    assert np.array_equal(a.v, b.v) and b.options()["initial_swarm"] == init and "initial_swarm" not in a.options()
    with pytest.raises(ValueError, match="inside the bounds"):
        ParticleSwarm(lb, ub, swarm_size=5, initial_swarm=[list(np.full(8, -1.0))])
    with pytest.raises(ValueError, match="k <= swarm_size"):
        ParticleSwarm(lb, ub, swarm_size=2, initial_swarm=[list(np.full(8, 0.5))] * 3)


def test_initial_preset_weights_are_a_particle(tmp_path):
    res, *_ = tune(args_for(tmp_path, "--workers", "1", "--generations", "1", "--initial", "preset"), progress=False)
    obj = objective_of(args_for(tmp_path))[0]
    # generation 0 only: the best is never worse than the preset's weights, which were evaluated
    assert res.f <= obj(obj.base.weights.vector())


def test_shipped_robust_weights_load_by_name():
    from av_foundation.params import config_path, shipped_weights
    assert "robust" in shipped_weights()
    path = config_path("weights/robust.yaml")
    w = load_weights("robust")
    assert w == load_weights(str(path))
    text = path.read_text()
    assert "--plants" in text and "robust" in text  # the file says how it was made
    # a PSO result: inside the bounds its command names
    from lpv_mpc_av.tune import pso_bounds
    lo, hi = pso_bounds(re.findall(r"--bounds (\S+)", text))
    assert np.all(w.vector() >= lo) and np.all(w.vector() <= hi)
    with pytest.raises(ParameterError, match="shipped weights name"):
        load_weights("no_such_weights")


def test_scaling_from_a_plant_parameter_file(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("plant:\n  ros__parameters:\n    cornering_scale: 0.8\n    mass_scale: 1.1\n    servo_tau: 0.05\n")
    cfg = plant_config("cr-std", str(f))
    assert (cfg.cornering_scale, cfg.mass_scale, cfg.servo_tau) == (0.8, 1.1, 0.05) and cfg.vehicle_set == 2
    g = tmp_path / "friction.yaml"
    g.write_text("friction: 0.7\n")
    with pytest.raises(ParameterError, match="tyres are linear"):
        plant_config("cr-st", str(g))
    assert rc_sim(tmp_path, "--plant", "linear", "--plant-params", str(tmp_path / "p.yaml")) == 0
    m = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert m["plant_config"]["cornering_scale"] == 0.8 and "cornering x0.8" in m["plant"]


def rc_sim(tmp_path, *extra):
    return cli.main(["sim", "--scenario", "parabola", "--duration", "1", "--out", str(tmp_path / "sim"), *extra])
