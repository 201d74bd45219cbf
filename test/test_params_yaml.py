"""ROS-free loading of ROS 2 parameter files (av_foundation.params.load_ros_params): the shipped
``/**`` files, node-name keys, namespaced ``/ns/node`` keys and wildcards, merged in file order as
ROS does; anything else a clear ParameterError. And how ``lpv-mpc run`` judges a run against what
was asked (requested vs achieved)."""
import string

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from av_foundation import params as P
from av_foundation.params import ParameterError, load_ros_params, ros_params_key_matches


def write(tmp_path, data, name="p.yaml"):
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return p


@pytest.mark.parametrize("name", ["plant", "reference", "controller"])
def test_shipped_files_use_slash_star_star_and_load(name):
    path = P.config_path(f"{name}.yaml")
    data = yaml.safe_load(path.read_text())
    assert list(data) == ["/**"], f"{path}: a node-specific key is dropped under a namespace"
    assert load_ros_params(path, name) == data["/**"]["ros__parameters"]
    assert load_ros_params(path, name, "/car1") == data["/**"]["ros__parameters"]
    assert load_ros_params(path) == data["/**"]["ros__parameters"]


@pytest.mark.parametrize("key", ["/**", "plant", "/plant", "/car1/plant", "/**/plant", "/*/plant", "/car1/*"])
def test_keys_that_apply_to_a_plant(tmp_path, key):
    f = write(tmp_path, {key: {"ros__parameters": {"mass": 1000.0}}})
    assert load_ros_params(f, "plant") == {"mass": 1000.0}  # a ROS-free tool: any namespace


def test_namespace_given_follows_ros_matching(tmp_path):
    f = write(tmp_path, {"/car1/plant": {"ros__parameters": {"mass": 1.0}},
                         "/car2/plant": {"ros__parameters": {"mass": 2.0}}})
    assert load_ros_params(f, "plant", "/car1") == {"mass": 1.0}
    assert load_ros_params(f, "plant", "car2") == {"mass": 2.0}
    with pytest.raises(ParameterError, match="several namespaces"):
        load_ros_params(f, "plant")
    with pytest.raises(ParameterError, match="no section for node 'plant'"):
        load_ros_params(f, "plant", "/car3")
    # as in ROS, a key without a leading slash is absolute: 'plant' is /plant, not /car1/plant
    g = write(tmp_path, {"plant": {"ros__parameters": {"mass": 3.0}}}, "g.yaml")
    with pytest.raises(ParameterError, match="no section"):
        load_ros_params(g, "plant", "/car1")
    assert load_ros_params(g, "plant", "/") == {"mass": 3.0}


def test_sections_merge_in_file_order(tmp_path):
    f = write(tmp_path, {"/**": {"ros__parameters": {"mass": 1.0, "lf": 1.0}},
                         "/car1/plant": {"ros__parameters": {"mass": 2.0}},
                         "/**/controller": {"ros__parameters": {"mass": 9.0}}})
    assert load_ros_params(f, "plant", "/car1") == {"mass": 2.0, "lf": 1.0}
    assert load_ros_params(f, "plant", "/car2") == {"mass": 1.0, "lf": 1.0}
    assert load_ros_params(f, "controller", "/a/b") == {"mass": 9.0, "lf": 1.0}


def test_weights_file_with_slash_star_star(tmp_path):
    w = P.THESIS_WEIGHTS["parabola"]
    f = write(tmp_path, {"/**": {"ros__parameters": {"q_diag": list(w.q), "r_diag": list(w.r)}}})
    assert P.load_weights(str(f)) == w


def test_key_matching_table():
    cases = [("/**", "plant", "/car1", True), ("/car1/**", "plant", "/car1", True),
             ("/car1/**", "plant", "/car2", False), ("/*/plant", "plant", "/", False),
             ("/**/plant", "plant", "/", True), ("/car1/plant", "reference", None, False),
             ("/a/*/plant", "plant", "/a/b", True), ("/a/*/plant", "plant", "/a/b/c", False)]
    for key, node, ns, want in cases:
        assert ros_params_key_matches(key, node, ns) is want, (key, node, ns)


TOKEN = st.text(alphabet=string.ascii_lowercase + "_", min_size=1, max_size=6)


@settings(max_examples=200, deadline=None)
@given(ns=st.lists(TOKEN, max_size=3), node=TOKEN)
def test_a_fully_qualified_key_matches_exactly_its_node(ns, node):
    key = "/" + "/".join(ns + [node])
    namespace = "/" + "/".join(ns)
    assert ros_params_key_matches(key, node, namespace)
    assert ros_params_key_matches("/**", node, namespace)
    assert ros_params_key_matches(key, node, None)
    assert not ros_params_key_matches(key, node + "x", namespace)
    assert not ros_params_key_matches(key, node, namespace.rstrip("/") + "/other")


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=200), st.binary(max_size=200).map(lambda b: b.decode("latin-1")),
                 st.recursive(st.none() | st.booleans() | st.integers() | st.text(max_size=8),
                              lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=8), c, max_size=3),
                              max_leaves=10).map(lambda d: yaml.safe_dump(d))))
def test_any_file_gives_params_or_a_parameter_error(tmp_path_factory, text):
    f = tmp_path_factory.mktemp("fuzz") / "p.yaml"
    f.write_text(text, encoding="utf-8", errors="surrogateescape")
    for node, ns in (("plant", None), ("plant", "/car1"), (None, None)):
        try:
            out = load_ros_params(f, node, ns)
        except ParameterError:
            continue
        assert isinstance(out, dict)


# ------------------------------------------------------------------ lpv-mpc run's judgement
def judged(outcome="completed", duration=10.0, ts=0.05, sim=True, **kw):
    from lpv_mpc_av.run_outcome import judge
    r = {"outcome": outcome, "issues": [], "error": "", "failure": "", **kw}
    judge(r, duration, ts, sim)
    return r


def test_a_run_that_did_what_was_asked_is_ok():
    r = judged(achieved_duration_s=10.0, steps=200)
    assert r["ok"] and r["outcome"] == "completed" and r["steps_requested"] == 200 and not r["error"]
    r = judged(sim=False, achieved_duration_s=9.999, steps=1000, controller_summary={"steps": 199})
    assert r["ok"], r["error"]


def test_a_short_run_is_incomplete_and_says_what_is_missing():
    r = judged(achieved_duration_s=6.95, steps=139)
    assert not r["ok"] and r["outcome"] == "incomplete"
    assert "ran 6.950 s of the 10 s asked" in r["error"] and "139 of 200 control periods" in r["error"]
    r = judged(sim=False, achieved_duration_s=10.0, steps=1000, controller_summary={"steps": 100})
    assert r["outcome"] == "incomplete" and "the controller answered 100 of the run's 200 periods" in r["error"]
    r = judged(achieved_duration_s=10.0, steps=200, issues=["the bag holds 150 of the run's 201 states (51 missing)"])
    assert r["outcome"] == "incomplete" and "51 missing" in r["error"]


def test_a_failed_run_is_reported_as_failed():
    r = judged("failed", achieved_duration_s=14.05, steps=281, failure="diverged: more than 100.0 m")
    assert not r["ok"] and r["outcome"] == "failed" and r["error"] == "the run failed: diverged: more than 100.0 m"


def test_a_realtime_run_whose_reference_learned_the_start_late_says_so():
    base = dict(sim=False, achieved_duration_s=10.0, steps=1000, controller_summary={"steps": 200})
    assert judged(**base, start_acked_s=0.01)["ok"]
    r = judged(**base, start_acked_s=1.3)
    assert r["outcome"] == "incomplete" and "the reference learned the run's start 1.30 s late" in r["error"]
    assert "never" in judged(**base, start_acked_s=None)["error"]
