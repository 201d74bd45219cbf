"""lpv-mpc identify: the fit recovers the parameters of a plant it did not know, with a servo
and a delay when asked, from simulated runs and from a bag; it refuses data that cannot identify."""
import collections
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from av_plant_sim.vehicle import Plant
from av_foundation import params as P
from lpv_mpc_av.identify import Dataset, IdentifyError, fit, yaw_rate_gain
from av_foundation.msg_math import measure_state
from lpv_mpc_av.sim import reference_waypoints, simulate
from lpv_mpc_controller.core import ControllerCore
from av_foundation.references import make_reference

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

# a plant the controller does not know: a light saloon with stiff tyres (linear-tyre bicycle)
TRUE = P.VehicleParams(mass=1093.0, inertia_z=1791.0, cornering_front=60000.0, cornering_rear=80000.0,
                       lf=1.156, lr=1.422)
BASE = dataclasses.replace(P.VehicleParams(), mass=TRUE.mass, lf=TRUE.lf, lr=TRUE.lr)  # measured ones


@pytest.fixture(scope="module")
def excite_run():
    res = simulate(make_reference("excite"), P.default_controller_config(), plant_vehicle=TRUE, duration=30.0)
    assert not res.aborted
    return Dataset(res.t, res.states, res.inputs, name="excite")


@pytest.mark.parametrize("vehicle", [P.VehicleParams(), TRUE])
def test_yaw_rate_gain_is_the_plants_steady_state(vehicle):
    """The closed-form gain equals the nonlinear plant's steady yaw rate at a small steering angle
    (about 1.67 1/s per rad at 21 m/s for the thesis SUV, the robust-control issue's figure)."""
    delta = 1e-3
    plant = Plant(vehicle, [21.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    for _ in range(400):  # 20 s: settled; a = mu g holds the speed
        x = plant.step((delta, vehicle.mu * vehicle.g), 0.05)
    assert x[3] / delta == pytest.approx(yaw_rate_gain(vehicle, x[0]), rel=2e-3)


def test_fit_recovers_tyres_and_inertia(excite_run):
    f = fit([excite_run], BASE)
    assert f.vehicle.cornering_front == pytest.approx(TRUE.cornering_front, rel=1e-3)
    assert f.vehicle.cornering_rear == pytest.approx(TRUE.cornering_rear, rel=1e-3)
    assert f.vehicle.inertia_z == pytest.approx(TRUE.inertia_z, rel=1e-3)
    assert f.yaw_rate_gain[15.0] == pytest.approx(yaw_rate_gain(TRUE, 15.0), rel=1e-3)
    assert f.delay == 0.0 and f.servo_tau == 0.0
    assert max(f.residual_rms.values()) < 1e-5


def _servo_delay_run(tau: float, delay_steps: int, duration: float = 30.0) -> Dataset:
    """The excitation run on TRUE with a first-order steering servo and a pure delay, integrated
    in ten substeps per period (the servo moves within a period)."""
    ref = make_reference("excite")
    cfg = P.default_controller_config()
    ts_ns = cfg.mpc.ts_ns
    ts = ts_ns / 1e9
    wp, steps = reference_waypoints(ref, duration, ts_ns, cfg.mpc.horizon)
    plant = Plant(TRUE, ref.initial_state(), substeps=1)
    core = ControllerCore(cfg)
    fifo = collections.deque([core.u_prev.copy()] * delay_steps)
    d_act = float(core.u_prev[0])
    xs, us = [plant.state], []
    for k in range(steps):
        u = core.compute(k * ts_ns, measure_state(plant.x), wp).u.copy()
        us.append(u)
        fifo.append(u)
        ua = fifo.popleft()
        for _ in range(10):
            d_act += (ua[0] - d_act) * (1.0 - math.exp(-ts / 10 / tau))
            plant.step((d_act, ua[1]), ts / 10)
        xs.append(plant.state)
    return Dataset(np.arange(len(xs)) * ts, np.array(xs), np.array(us), name="servo")


def test_fit_recovers_servo_and_delay():
    data = _servo_delay_run(tau=0.08, delay_steps=2)
    f = fit([data], BASE, fit_servo=True, fit_delay=True, max_delay=0.15)
    assert f.delay == pytest.approx(0.1)
    assert f.servo_tau == pytest.approx(0.08, rel=0.15)
    assert f.yaw_rate_gain[15.0] == pytest.approx(yaw_rate_gain(TRUE, 15.0), rel=0.02)
    plain = fit([data], BASE)  # without the actuator model the same data give a wrong vehicle
    assert abs(plain.yaw_rate_gain[15.0] / yaw_rate_gain(TRUE, 15.0) - 1.0) > 0.2


def test_a_straight_run_does_not_identify_anything():
    res = simulate(make_reference("ramp"), P.thesis_preset("ramp"), duration=5.0)
    with pytest.raises(IdentifyError, match="excite"):
        fit([Dataset(res.t, res.states, res.inputs)], BASE)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(0, 40), bad=st.sampled_from(["nan", "shape", "stamps", "none"]))
def test_dataset_refuses_unusable_arrays(n, bad):
    t = np.arange(n) * 0.05
    states = np.tile([10.0, 0.0, 0.0, 0.0, 0.0, 0.0], (n, 1))
    inputs = np.zeros((max(n - 1, 0), 2))
    if bad == "nan" and n:
        states[n // 2, 1] = math.nan
    elif bad == "shape":
        inputs = np.zeros((n, 2))
    elif bad == "stamps" and n > 1:
        t[-1] = t[0]
    try:
        Dataset(t, states, inputs)
    except IdentifyError:
        return
    assert bad == "none" or (bad == "nan" and n == 0) or (bad == "stamps" and n <= 1)
    assert n >= 20


def _command_cdr(t_ns, u) -> bytes:
    """sensor_msgs/JointState as a DDS payload (rosbags' serializer: rclpy's serialize_message on the
    Kilted wheels appends 8 stray bytes to JointState, which strict readers reject)."""
    from lpv_mpc_av.bag.msgdefs import _store
    ts = _store()
    t = ts.types
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=t_ns // 10**9,
                                                                              nanosec=t_ns % 10**9),
                                        frame_id=""),
        name=["steering_angle", "acceleration"], position=np.array(u, dtype=float),
        velocity=np.array([], dtype=float), effort=np.array([], dtype=float))
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def test_identify_command_on_a_bag(tmp_path, excite_run):
    """lpv-mpc identify BAG --out FILE: a recorded run in, a controller parameter file out that the
    controller's loaders accept, with the identified vehicle."""
    from rclpy.serialization import serialize_message

    from av_foundation.ros import conv as C
    from lpv_mpc_av.bag.qos import QosProfile
    from lpv_mpc_av.bag.writer import BagWriter
    from lpv_mpc_av.cli import main

    bag = tmp_path / "bag"
    t0 = 1_700_000_000 * 10**9  # a wall-clock origin, as lock-step runs have
    with BagWriter(bag) as w:
        w.add_topic("/vehicle/state", "nav_msgs/msg/Odometry", [QosProfile()])
        w.add_topic("/control/command", "sensor_msgs/msg/JointState", [QosProfile()])
        for k, x in enumerate(excite_run.states):
            t_ns = t0 + k * 50_000_000
            w.write("/vehicle/state", t_ns, serialize_message(C.state_msg(t_ns, x)))
            if k < len(excite_run.inputs):
                w.write("/control/command", t_ns + 1000, _command_cdr(t_ns, excite_run.inputs[k]))
    out = tmp_path / "identified.yaml"
    assert main(["identify", str(bag), "--out", str(out), "--mass", str(TRUE.mass), "--lf", str(TRUE.lf),
                 "--lr", str(TRUE.lr)]) == 0
    cfg = P.controller_config_from_params(P.load_ros_params(out, "controller"))
    assert cfg.vehicle.cornering_front == pytest.approx(TRUE.cornering_front, rel=1e-3)
    assert cfg.vehicle.inertia_z == pytest.approx(TRUE.inertia_z, rel=1e-3)
    assert main(["identify", str(tmp_path / "missing"), "--out", str(out)]) == 2


def _write_run_bag(bag, states, inputs, t0=1_700_000_000 * 10**9, ts_ns=50_000_000):
    """A bag of a run as the recorder writes it: /vehicle/state (Odometry) and /control/command."""
    from rclpy.serialization import serialize_message

    from av_foundation.ros import conv as C
    from lpv_mpc_av.bag.qos import QosProfile
    from lpv_mpc_av.bag.writer import BagWriter
    with BagWriter(bag) as w:
        w.add_topic("/vehicle/state", "nav_msgs/msg/Odometry", [QosProfile()])
        w.add_topic("/control/command", "sensor_msgs/msg/JointState", [QosProfile()])
        for k, x in enumerate(states):
            t_ns = t0 + k * ts_ns
            w.write("/vehicle/state", t_ns, serialize_message(C.state_msg(t_ns, x)))
            if k < len(inputs):
                w.write("/control/command", t_ns + 1000, _command_cdr(t_ns, inputs[k]))


@pytest.mark.parametrize("model, param_set", [("cr-st", "2"), ("cr-std", "1")])
def test_identified_commonroad_vehicle(tmp_path, model, param_set):
    """A vehicle nobody here wrote (CommonRoad ST BMW 320i, STD Ford Escort, each with its 0.05 s
    steering servo): the excitation run, driven by the default controller that does not know the
    car, recorded to a bag; identify fits the linear-tyre model and the servo lag; the identified
    yaw-rate gain is within 10 % of the plant's own steady-state gain, and with the identified
    parameters and the fitted servo lag in the prediction (``servo_tau``, as identify writes it)
    the lane change is tracked within 0.2 m."""
    import dataclasses as dc

    from av_plant_sim.plants import equivalent_vehicle, make_plant
    from lpv_mpc_av.identify import dataset_from_bag
    pytest.importorskip("vehiclemodels")
    plant = P.plant_config(model, param_set)
    cfg = P.default_controller_config()
    geometry = equivalent_vehicle(plant, cfg.vehicle)   # mass and axle distances: measured, given
    base = dc.replace(cfg.vehicle, mass=geometry.mass, lf=geometry.lf, lr=geometry.lr, mu=geometry.mu)
    run = simulate(make_reference("excite"), cfg, plant=plant, duration=40.0)
    assert not run.aborted
    bag = tmp_path / "excite"
    _write_run_bag(bag, run.states, run.inputs)
    f = fit([dataset_from_bag(bag)], base, fit_servo=True)
    car = make_plant(plant, cfg.vehicle, [15.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    for _ in range(400):  # 20 s at a small constant steering angle: the steady state
        x = car.step((0.005, 0.0), 0.05)
    assert f.yaw_rate_gain[15.0] == pytest.approx(x[3] / 0.005, rel=0.10)
    assert 0.02 < f.servo_tau < 0.1
    tuned = cfg.replace(vehicle=f.vehicle, mpc=dc.replace(cfg.mpc, servo_tau=round(f.servo_tau, 3)))
    lane = simulate(make_reference("lane_change"), tuned, plant=plant)
    assert not lane.aborted and lane.metrics["cross_track_max_m"] < 0.2
