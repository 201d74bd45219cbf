"""The shipped viewer set-ups (config/rviz, config/foxglove): they parse, show only topics of the
run's contract (av_foundation.ros.topics.TOPIC_TYPES) and setup.py installs them."""
import json
import pathlib
import runpy

import pytest
import yaml

from av_foundation.ros import topics as T

ROOT = pathlib.Path(__file__).resolve().parents[1]
RVIZ = ROOT / "config" / "rviz" / "lpv_mpc_av.rviz"
FOXGLOVE = ROOT / "config" / "foxglove" / "lpv_mpc_av.json"
CONTRACT = {T.resolve(t) for t in T.TOPIC_TYPES}
SHOWN = {T.resolve(t) for t in (T.FULL_PATH, T.REFERENCE, T.PREDICTED, T.STATE)}


def _walk(node):
    if isinstance(node, dict):
        yield node
        for v in node.values():
            yield from _walk(v)
    elif isinstance(node, list):
        for v in node:
            yield from _walk(v)


def rviz_displays() -> dict:
    """topic -> display class of every display of the RViz config."""
    doc = yaml.safe_load(RVIZ.read_text())
    assert doc["Visualization Manager"]["Global Options"]["Fixed Frame"] == "map"
    return {d["Topic"]["Value"]: d["Class"] for d in doc["Visualization Manager"]["Displays"] if "Topic" in d}


def foxglove_topics() -> set:
    doc = json.loads(FOXGLOVE.read_text())
    panels = doc["configById"]
    found = set()
    for pid, cfg in panels.items():
        if pid.startswith("3D!"):
            found |= set(cfg["topics"])
        for n in _walk(cfg):
            for key in ("value", "topicPath"):
                if isinstance(n.get(key), str) and n[key].startswith("/"):
                    found.add(n[key].split(".")[0])

    def leaves(node):  # every panel the layout tree places exists
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert set(leaves(doc["layout"])) == set(panels)
    return found


def test_rviz_config_shows_the_paths_and_the_vehicle():
    displays = rviz_displays()
    assert set(displays) <= CONTRACT, set(displays) - CONTRACT
    assert set(displays) == SHOWN
    for topic in SHOWN - {T.resolve(T.STATE)}:
        assert displays[topic] == "rviz_default_plugins/Path"
    assert displays[T.resolve(T.STATE)] == "rviz_default_plugins/Odometry"


def test_rviz_qos_matches_what_the_publishers_offer():
    doc = yaml.safe_load(RVIZ.read_text())
    for d in doc["Visualization Manager"]["Displays"]:
        if "Topic" in d:
            offered = T.OFFERED[d["Topic"]["Value"].lstrip("/")]
            # a transient-local subscription to a volatile publisher never matches
            assert offered.latched or d["Topic"]["Durability Policy"] == "Volatile", d["Name"]


def test_foxglove_layout_shows_contract_topics():
    topics = foxglove_topics()
    assert topics <= CONTRACT, topics - CONTRACT
    assert SHOWN <= topics


def test_setup_installs_the_viewer_configs(monkeypatch):
    import setuptools
    captured = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: captured.update(kw))
    monkeypatch.chdir(ROOT)
    runpy.run_path(str(ROOT / "setup.py"), run_name="__main__")
    installed = {f for _dest, files in captured["data_files"] for f in files}
    dests = {f: d for d, files in captured["data_files"] for f in files}
    for path in (RVIZ, FOXGLOVE):
        rel = str(path.relative_to(ROOT))
        assert rel in installed, rel
        assert dests[rel] == "share/lpv_mpc_av/" + str(path.parent.relative_to(ROOT))


@pytest.mark.parametrize("doc", ["docs/visualisation.md"])
def test_docs_name_both_files(doc):
    text = (ROOT / doc).read_text()
    assert "config/rviz/lpv_mpc_av.rviz" in text and "config/foxglove/lpv_mpc_av.json" in text
