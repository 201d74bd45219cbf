"""Plant, reference and controller of lpv_mpc_av in closed loop (on a ROS 2 install).

    ros2 launch lpv_mpc_av sim.launch.py                                   # real time, U-shape, lpv
    ros2 launch lpv_mpc_av sim.launch.py mode:=lockstep scenario:=parabola formulation:=lti
    ros2 launch lpv_mpc_av sim.launch.py namespace:=car1 duration:=30.0    # a second vehicle: car2 ...

Parameters come from share/lpv_mpc_av/config/{plant,reference,controller}.yaml (``/**`` keys, so
they apply in any namespace); the arguments override the scenario, the formulation, the mode
(passed to all three nodes; default realtime) and the duration, and put the nodes in a namespace.
The run starts when the controller's first command reaches the plant (``vehicle/start`` carries
t0 to the reference), so start-up order and time do not matter. In lockstep the plant publishes
the run's clock and the other nodes follow it (they set use_sim_time themselves); with a namespace
that clock is ``<namespace>/clock`` (or ``clock_topic:=``). The plant exits when the run is over,
which ends the launch (:func:`lpv_mpc_av.launch_spec.plant_exit`): the plant's exit 0 (completed)
ends it with exit 0; any other (3: the run failed, diverged or left the model's domain; 2: bad
configuration; a signal) is raised in the exit handler, so ``ros2 launch`` stops the other nodes and
exits 1 (launch passes no exit code through its Shutdown event), the log saying which. A launch
stopped before the plant finished (Ctrl-C) logs that the run was INTERRUPTED (and exits 0: launch
sets no code for a signal). What each node gets is :func:`lpv_mpc_av.launch_spec.sim_nodes` (also used by
the tests, which cannot run ``ros2 launch`` without a ROS install). Without a ROS install,
``lpv-mpc run`` starts the same three nodes.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit, OnShutdown
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from lpv_mpc_av.launch_spec import LAUNCH_ARGUMENTS, PACKAGE, plant_exit, shutdown_note, sim_nodes

_PLANT = {"code": None}  # the plant's exit code once it has exited


def _plant_exited(event, _context):
    _PLANT["code"] = event.returncode
    reason = plant_exit(event.returncode)  # raises RunFailed for a non-zero code: ros2 launch exits 1
    return [LogInfo(msg=reason), EmitEvent(event=Shutdown(reason=reason))]


def _shutting_down(event, _context):
    note = shutdown_note(getattr(event, "reason", ""), _PLANT["code"])
    return [LogInfo(msg=note)] if note else None


def _launch_setup(context, *_args, **_kwargs):
    value = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    config = os.path.join(get_package_share_directory(PACKAGE), "config")
    nodes = sim_nodes(config, scenario=value("scenario"), formulation=value("formulation"), mode=value("mode"),
                      duration=value("duration"), namespace=value("namespace"), clock=value("clock_topic"))
    actions = []
    for n in nodes:
        actions.append(Node(package=PACKAGE, executable=n.executable, name=n.name, namespace=n.namespace or None,
                            output="screen", parameters=n.param_files + [n.params], remappings=n.remappings))
    plant = actions[-1]
    done = RegisterEventHandler(OnProcessExit(target_action=plant, on_exit=_plant_exited),
                                condition=IfCondition(LaunchConfiguration("shutdown_when_done")))
    return actions + [done, RegisterEventHandler(OnShutdown(on_shutdown=_shutting_down))]


def generate_launch_description():
    args = [DeclareLaunchArgument(name, default_value=default, description=desc)
            for name, default, desc in LAUNCH_ARGUMENTS]
    return LaunchDescription(args + [OpaqueFunction(function=_launch_setup)])
