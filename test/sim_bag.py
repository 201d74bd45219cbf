"""A run-contract bag of a ROS-free closed-loop run (lpv_mpc_av.sim.simulate), written without ROS
(rosbags' CDR serialiser): states, commands, the controller/debug figures and custom_data as
``lpv-mpc run --bag`` leaves them (scenario, controller parameters, mode, plant)."""
from __future__ import annotations

import numpy as np
import yaml

from lpv_mpc_av.bag.contract import MODE_KEY
from lpv_mpc_av.bag.msgdefs import _store
from lpv_mpc_av.bag.qos import QosProfile
from lpv_mpc_av.bag.replay_check import CUSTOM_ABORTED_KEY, CUSTOM_PARAMS_KEY, CUSTOM_PLANT_KEY, CUSTOM_SCENARIO_KEY
from lpv_mpc_av.bag.writer import BagWriter
from av_foundation.msg_math import yaw_to_quat

T0_NS = 1_700_000_000 * 10**9


def write_sim_bag(result, bag_dir, scenario: str, plant: str = "linear") -> None:
    from lpv_mpc_av.ros_run import controller_params
    ts = _store()
    t = ts.types

    def header(ns):
        return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                        frame_id="map")

    def vec(x=0.0, y=0.0, z=0.0):
        return t["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    custom = {CUSTOM_SCENARIO_KEY: scenario, CUSTOM_PARAMS_KEY: yaml.safe_dump(controller_params(result.cfg)),
              MODE_KEY: "lockstep", CUSTOM_PLANT_KEY: plant}
    if result.aborted:
        custom[CUSTOM_ABORTED_KEY] = result.aborted
    c = result.cfg.constraints
    with BagWriter(bag_dir, custom_data=custom) as w:
        w.add_topic("/vehicle/state", "nav_msgs/msg/Odometry", [QosProfile()])
        w.add_topic("/control/command", "sensor_msgs/msg/JointState", [QosProfile()])
        w.add_topic("/controller/debug", "diagnostic_msgs/msg/DiagnosticArray", [QosProfile()])
        for k, x in enumerate(result.states):
            ns = T0_NS + int(round(result.t[k] * 1e9))
            qz, qw = yaw_to_quat(float(x[2]))
            pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=float(x[4]), y=float(x[5]), z=0.0),
                                               orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=qz, w=qw))
            odom = t["nav_msgs/msg/Odometry"](
                header=header(ns), child_frame_id="base_link",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](linear=vec(x[0], x[1]), angular=vec(z=x[3])),
                    covariance=np.zeros(36)))
            w.write("/vehicle/state", ns, bytes(ts.serialize_cdr(odom, "nav_msgs/msg/Odometry")))
            if k >= len(result.inputs):
                break
            u = result.inputs[k]
            cmd = t["sensor_msgs/msg/JointState"](header=header(ns), name=["steering_angle", "acceleration"],
                                                  position=np.array(u, dtype=float), velocity=np.zeros(0),
                                                  effort=np.zeros(0))
            w.write("/control/command", ns + 1000, bytes(ts.serialize_cdr(cmd, "sensor_msgs/msg/JointState")))
            values = {"formulation": result.cfg.formulation, "mpc_step_ms": result.step_s[k] * 1e3,
                      "solve_ms": result.qp_solve_s[k] * 1e3, "qp_failures": int(np.sum(~result.solved[:k + 1])),
                      "active_delta": int(abs(u[0]) >= c.delta_max - 1e-6),
                      "active_soft_vx": float(result.slack[k, 0]), "active_soft_vy": 1e-12 * (k % 2)}
            st = t["diagnostic_msgs/msg/DiagnosticStatus"](
                level=0, name="controller: step", message="ok", hardware_id="",
                values=[t["diagnostic_msgs/msg/KeyValue"](key=key, value=str(v)) for key, v in values.items()])
            arr = t["diagnostic_msgs/msg/DiagnosticArray"](header=header(ns), status=[st])
            w.write("/controller/debug", ns + 2000, bytes(ts.serialize_cdr(arr, "diagnostic_msgs/msg/DiagnosticArray")))
