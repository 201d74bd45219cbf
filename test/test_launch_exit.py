"""How ``ros2 launch lpv_mpc_av sim.launch.py`` ends (lpv_mpc_av.launch_spec.plant_exit and
shutdown_note): the plant's exit 0 shuts the launch down normally, any other code is raised in
the exit handler (so launch stops the nodes and exits non-zero), and a launch stopped before the
plant finished says the run was interrupted. There is no ``launch`` / ``launch_ros`` wheel here:
the launch file is loaded against stand-ins of their classes that record what it builds, and its
handlers are called as launch calls them."""
import importlib.util
import pathlib
import sys
import types

import pytest

from lpv_mpc_av import launch_spec as L

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_plant_exit_codes():
    assert "the run completed" in L.plant_exit(0)
    with pytest.raises(L.RunFailed, match="plant exited with code 3: the run FAILED"):
        L.plant_exit(3)
    with pytest.raises(L.RunFailed, match="code 2: bad configuration"):
        L.plant_exit(2)
    with pytest.raises(L.RunFailed, match="killed by signal 9"):
        L.plant_exit(-9)
    with pytest.raises(L.RunFailed, match="exit code 1"):
        L.plant_exit(1)
    assert L.shutdown_note("plant exit 0: the run completed", 0) is None
    assert L.shutdown_note("ctrl-c (SIGINT)", None).startswith("INTERRUPTED before the plant finished")
    assert "ctrl-c (SIGINT)" in L.shutdown_note("ctrl-c (SIGINT)", None)


class Recorded:
    """A stand-in of a launch class: keeps its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub(name, **classes):
    mod = types.ModuleType(name)
    for k, v in classes.items():
        setattr(mod, k, v)
    return mod


@pytest.fixture
def launch_file(monkeypatch, tmp_path):
    made = {n: type(n, (Recorded,), {}) for n in (
        "LaunchDescription", "DeclareLaunchArgument", "EmitEvent", "LogInfo", "OpaqueFunction",
        "RegisterEventHandler", "IfCondition", "OnProcessExit", "OnShutdown", "Shutdown", "Node")}

    class LaunchConfiguration(Recorded):
        def perform(self, context):
            return context[self.args[0]]

    stubs = {
        "launch": _stub("launch", LaunchDescription=made["LaunchDescription"]),
        "launch.actions": _stub("launch.actions", **{k: made[k] for k in (
            "DeclareLaunchArgument", "EmitEvent", "LogInfo", "OpaqueFunction", "RegisterEventHandler")}),
        "launch.conditions": _stub("launch.conditions", IfCondition=made["IfCondition"]),
        "launch.event_handlers": _stub("launch.event_handlers", OnProcessExit=made["OnProcessExit"],
                                       OnShutdown=made["OnShutdown"]),
        "launch.events": _stub("launch.events", Shutdown=made["Shutdown"]),
        "launch.substitutions": _stub("launch.substitutions", LaunchConfiguration=LaunchConfiguration),
        "launch_ros": _stub("launch_ros"),
        "launch_ros.actions": _stub("launch_ros.actions", Node=made["Node"]),
        "ament_index_python": _stub("ament_index_python"),
        "ament_index_python.packages": _stub("ament_index_python.packages",
                                             get_package_share_directory=lambda pkg: str(tmp_path)),
    }
    for k, v in stubs.items():
        monkeypatch.setitem(sys.modules, k, v)
    spec = importlib.util.spec_from_file_location("sim_launch_under_test", ROOT / "launch" / "sim.launch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod, made


def _actions(mod, made):
    desc = mod.generate_launch_description()
    (entities,) = desc.args
    setup = [e for e in entities if isinstance(e, made["OpaqueFunction"])][0]
    context = {name: default for name, default, _ in L.LAUNCH_ARGUMENTS}
    return setup.kwargs["function"](context)


def test_the_launch_ends_with_the_plants_outcome(launch_file):
    mod, made = launch_file
    actions = _actions(mod, made)
    nodes = [a for a in actions if isinstance(a, made["Node"])]
    assert [n.kwargs["executable"] for n in nodes] == ["reference", "controller", "plant"]
    handlers = [a.args[0] for a in actions if isinstance(a, made["RegisterEventHandler"])]
    on_exit = [h for h in handlers if isinstance(h, made["OnProcessExit"])]
    on_shutdown = [h for h in handlers if isinstance(h, made["OnShutdown"])]
    assert len(on_exit) == 1 and on_exit[0].kwargs["target_action"] is nodes[-1]
    assert len(on_shutdown) == 1
    exited = on_exit[0].kwargs["on_exit"]
    shutting = on_shutdown[0].kwargs["on_shutdown"]
    # interrupted (Ctrl-C before the plant's end): said so
    (note,) = shutting(types.SimpleNamespace(reason="ctrl-c (SIGINT)"), None)
    assert "INTERRUPTED" in note.kwargs["msg"]
    # a failed run: raised, so launch stops everything and exits non-zero
    with pytest.raises(L.RunFailed, match="code 3: the run FAILED"):
        exited(types.SimpleNamespace(returncode=3), None)
    # a completed run: a normal Shutdown, and no "interrupted" afterwards
    mod._PLANT["code"] = None
    out = exited(types.SimpleNamespace(returncode=0), None)
    shutdown = [a.kwargs["event"] for a in out if isinstance(a, made["EmitEvent"])]
    assert len(shutdown) == 1 and "the run completed" in shutdown[0].kwargs["reason"]
    assert shutting(types.SimpleNamespace(reason=shutdown[0].kwargs["reason"]), None) is None
