"""The command types' field values (av_foundation.ros.commands), without ROS.

- from a real MPC step: speed = the plan's predicted Vx at the next step, steering rate = the
  plan's (delta_{k+1} - delta_k) / Ts, acceleration = the net dVx/dt the input a gives at the
  state (the vehicle model's first row), jerk 0; the plant's inverse recovers a;
- the safe command (no plan): rate 0, speed = Vx + a Ts, never NaN even for a NaN state;
- each field dict reads back (what the plant applies) to the input that was sent; non-finite
  values are refused (hypothesis over arbitrary floats);
- the build tool's rewrite of foreign include paths touches only paths that do not exist.
"""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from av_foundation.ros import commands as K
from av_foundation import params as P
from lpv_mpc_controller.core import ControllerCore
from av_foundation.references import make_reference
from av_foundation.waypoints import Waypoints

TS = 0.05


def _mpc_command(offset_y=0.4):
    """A real MPC step on the parabola, started off the path so the plan steers."""
    cfg = P.thesis_preset("parabola", "lpv")
    core = ControllerCore(cfg)
    ref = make_reference("parabola")
    t = np.arange(0, 40) * TS
    wp = ref.sample(t)
    wp = Waypoints(t_ns=np.round(t * 1e9).astype(np.int64), x=wp.x, y=wp.y, yaw=wp.psi)
    x = np.array(ref.initial_state(), dtype=float)
    x[5] += offset_y
    return core.compute(0, x, wp), x


def test_planned_command_from_a_real_mpc_step():
    cmd, x = _mpc_command()
    res = cmd.result
    assert res is not None and res.solved
    veh = P.VehicleParams()
    pc = K.planned_command(0, cmd.u, res, x, TS, veh)
    assert pc.planned
    assert pc.delta == cmd.u[0] and pc.accel_input == cmd.u[1]
    # net acceleration: Vx' = a - mu g - Fyf sin(delta) / m + psidot Vy, written out here
    fyf = veh.cornering_front * (cmd.u[0] - (x[1] + veh.lf * x[3]) / x[0])
    want = cmd.u[1] - veh.mu * veh.g - fyf * math.sin(cmd.u[0]) / veh.mass + x[3] * x[1]
    assert pc.accel == pytest.approx(want, rel=1e-12, abs=1e-15)
    assert pc.accel != pytest.approx(pc.accel_input, abs=0.1)  # rolling resistance alone is 0.2
    # the plant's inverse gives back the model input
    assert K.input_acceleration(x, pc.delta, pc.accel, veh) == pytest.approx(cmd.u[1], abs=1e-12)
    assert pc.speed == res.x_pred[1, 0]
    assert pc.delta_rate == pytest.approx((res.u_plan[1, 0] - res.u_plan[0, 0]) / TS, abs=0)
    assert pc.delta_rate != 0.0            # off the path: the plan steers
    # within the rate limit (to OSQP's tolerance)
    assert abs(pc.delta_rate) <= P.Constraints().ddelta_max / TS * (1 + 1e-4)
    assert pc.jerk == 0.0
    # the next planned Vx follows the model, not the measured speed
    assert pc.speed != x[0]


def test_safe_command_values_are_finite():
    u = (0.1, -0.3)
    veh = P.VehicleParams()
    mug = veh.mu * veh.g
    pc = K.planned_command(5, u, None, [10.0, 0, 0, 0, 0, 0], TS, veh)
    assert not pc.planned and pc.delta_rate == 0.0
    assert pc.accel == pytest.approx(-0.3 - mug - veh.cornering_front * 0.1 * math.sin(0.1) / veh.mass)
    assert pc.speed == pytest.approx(10.0 + pc.accel * TS)
    prev = pc
    pc = K.planned_command(6, u, None, [math.nan] * 6, TS, veh, prev)
    assert pc.accel == pytest.approx(-0.3 - mug)        # no usable state: the straight-line value
    assert pc.speed == pytest.approx(max(0.0, prev.speed + pc.accel * TS))
    pc = K.planned_command(7, (0.0, -1.0), None, [0.01, 0, 0, 0, 0, 0], TS, veh)
    assert pc.speed == 0.0                  # never a negative speed
    pc = K.planned_command(8, (0.0, 0.0), None, None, TS, veh)
    assert pc.speed == 0.0 and math.isfinite(pc.accel)
    pc = K.planned_command(9, (0.0, 0.0), None, [0.0, 0, 0, 0, 0, 0], TS, veh)   # Vx = 0: singular model
    assert math.isfinite(pc.accel)


def test_field_dicts():
    cmd, x = _mpc_command()
    pc = K.planned_command(123_000_000, cmd.u, cmd.result, x, TS, P.VehicleParams())
    a = K.ackermann_fields(pc, "base_link")
    assert a == {"stamp_ns": 123_000_000, "frame_id": "base_link", "steering_angle": pc.delta,
                 "steering_angle_velocity": pc.delta_rate, "speed": pc.speed, "acceleration": pc.accel,
                 "jerk": 0.0}
    w = K.autoware_fields(pc, 456)
    assert w["stamp_ns"] == 456 and w["control_time_ns"] == 0
    assert w["steering_tire_angle"] == pc.delta and w["steering_tire_rotation_rate"] == pc.delta_rate
    assert w["velocity"] == pc.speed and w["acceleration"] == pc.accel and w["jerk"] == 0.0
    assert w["is_defined_steering_tire_rotation_rate"] and w["is_defined_acceleration"]
    assert not w["is_defined_jerk"]
    assert K.input_of(a, K.ACKERMANN) == (123_000_000, (pc.delta, pc.accel))
    assert K.input_of(w, K.AUTOWARE) == (456, (pc.delta, pc.accel))


floats = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=300, deadline=None)
@given(delta=floats, accel=floats, other=floats, stamp=st.integers(0, 2**62),
       kind=st.sampled_from([K.ACKERMANN, K.AUTOWARE]))
def test_reading_commands_refuses_non_finite_values(delta, accel, other, stamp, kind):
    pc = K.PlannedCommand(stamp, TS, delta, accel, other, other)
    values = K.ackermann_fields(pc) if kind == K.ACKERMANN else K.autoware_fields(pc, stamp)
    if math.isfinite(delta) and math.isfinite(accel):
        assert K.input_of(values, kind) == (stamp, (delta, accel))
    else:
        with pytest.raises(K.CommandError, match="not finite"):
            K.input_of(values, kind)


def test_unknown_command_type_is_a_config_error():
    from av_foundation.ros.params import ConfigError
    with pytest.raises(ConfigError, match="not one of joint_state, ackermann, autoware"):
        K.message_class("twist")
    spec = K.command_type_spec()
    assert spec.default == K.JOINT_STATE and spec.choices == K.COMMAND_TYPES and spec.read_only


def test_rewrite_foreign_includes(tmp_path):
    from lpv_mpc_av.tools.build_interfaces import rewrite_foreign_includes
    cm = tmp_path / "share" / "std_msgs" / "cmake"
    cm.mkdir(parents=True)
    real = tmp_path / "inc"
    (real / "python3.11").mkdir(parents=True)
    f = cm / "export_std_msgs__rosidl_generator_pyExport.cmake"
    f.write_text('INTERFACE_INCLUDE_DIRECTORIES "/opt/python/cp311-cp311/include/python3.11;'
                 '/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"\n')
    keep = cm / "other.cmake"
    keep.write_text(f'set(x "{real}/python3.11")\n')
    n = rewrite_foreign_includes(tmp_path, "/venv/include/python3.11", "/venv/numpy/include")
    assert n == 1
    assert f.read_text() == 'INTERFACE_INCLUDE_DIRECTORIES "/venv/include/python3.11;/venv/numpy/include"\n'
    assert keep.read_text() == f'set(x "{real}/python3.11")\n'   # an existing path stays
    assert rewrite_foreign_includes(tmp_path, "/venv/include/python3.11", "/venv/numpy/include") == 0
