"""Scenario configuration: the built-in scenarios, TOML loading, and clear errors."""

import numpy as np
import pytest

import dmpc
from dmpc import ConfigError, GraphError, ScenarioConfig, load_config, load_scenario


def test_default_scenarios_have_the_issue_numbers():
    for name, duration in (("sine", 60.0), ("circle", 63.0)):
        cfg = load_scenario(name)
        assert cfg.name == name and cfg.reference.kind == name
        assert (cfg.Ts, cfg.horizon, cfg.duration, cfg.d_safe) == (0.1, 10, duration, 0.5)
        w = cfg.weights.matrices()
        np.testing.assert_array_equal(w["Q"], np.diag([10, 10, 1]))
        np.testing.assert_array_equal(w["Qc"], np.diag([1, 1, 0.1]))
        np.testing.assert_array_equal(w["R"], np.diag([0.1, 0.1, 0.1]))
        np.testing.assert_array_equal(w["Qf"], 10 * w["Q"])
        np.testing.assert_array_equal(cfg.bounds.upper, [1.5, 1.5, 2.0])
        np.testing.assert_array_equal(cfg.bounds.lower, [-1.5, -1.5, -2.0])
        assert cfg.formation.offsets == ((0, 0), (-1, 1), (-1, -1), (-2, 2), (-2, -2))
        assert cfg.formation.initial_offsets[1:] == (
            (0.4, -0.3, 0.2), (-0.3, 0.4, -0.2), (0.5, 0.2, 0.3), (-0.2, -0.5, -0.3))
        assert cfg.build_graph() == dmpc.Graph.paper()
        assert cfg.noise.state_std == (0.01,) * 3 and cfg.noise.input_std == (0.02,) * 3
        assert cfg.metrics_skip == 5.0
        assert cfg.solver.hessian == "bfgs" and cfg.solver.gradient == "analytic"
        assert cfg.controller.collision == "constraint"
        assert cfg.controller.exchange == "synchronous"
    assert load_scenario("circle").steps == 630


def test_references_of_the_paper():
    sine = load_scenario("sine").reference.build()
    t = np.array([0.0, 3.0, 10.0])
    P = sine.pose(t)
    np.testing.assert_allclose(P[:, 0], 0.5 * t)
    np.testing.assert_allclose(P[:, 1], 2 * np.sin(0.25 * t))
    v = sine.velocity(t)
    np.testing.assert_allclose(P[:, 2], np.arctan2(v[:, 1], v[:, 0]))  # along the tangent
    circ = load_scenario("circle").reference.build()
    P = circ.pose(np.array([0.0, 10 * np.pi, 20 * np.pi]))  # 0, half and full lap at 0.5 m/s
    np.testing.assert_allclose(P[:, :2], [[0, 0], [0, 10], [0, 0]], atol=1e-12)
    np.testing.assert_allclose(P[:, 2], [0, np.pi, 2 * np.pi])  # continuous heading, ccw
    np.testing.assert_allclose(np.linalg.norm(circ.velocity(np.r_[1.0, 7.0])[:, :2], axis=1), 0.5)
    # the velocity is the derivative of the pose
    h = 1e-6
    for ref in (sine, circ):
        for tt in (0.3, 17.0):
            fd = (ref.pose(tt + h) - ref.pose(tt - h)) / (2 * h)
            np.testing.assert_allclose(ref.velocity(tt), fd, atol=1e-7)


def test_replace_and_dotted_names():
    cfg = load_scenario("sine")
    c2 = cfg.replace(horizon=20, **{"solver.hessian": "gauss-newton", "noise.enabled": False})
    assert c2.horizon == 20 and c2.solver.hessian == "gauss-newton" and not c2.noise.enabled
    assert cfg.horizon == 10  # frozen, unchanged
    c3 = cfg.replace(**{"weights.Q": [1, 2, 3]})
    np.testing.assert_array_equal(c3.weights.matrices()["Qf"], np.diag([10, 20, 30]))


def test_toml_file_is_merged_on_the_scenario(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('scenario = "sine"\nhorizon = 15\n[solver]\nhessian = "sr1"\n'
                 '[reference]\namplitude = 1.0\n')
    cfg = load_config(f)
    assert cfg.name == "sine" and cfg.horizon == 15 and cfg.solver.hessian == "sr1"
    assert cfg.reference.params["amplitude"] == 1.0 and cfg.reference.params["speed"] == 0.5


@pytest.mark.parametrize(
    "text, match",
    [
        ("horizonn = 3\n", r"unknown key 'horizonn'"),
        ("[solver]\nhesian = 'bfgs'\n", r"unknown key 'solver.hesian'"),
        ("[reference]\nradius = 3.0\n", r"unknown key\(s\) \['radius'\] for reference.kind='sine'"),
        ("[noise]\nstate_std = [0.1, -0.1, 0.0]\n", r"noise.state_std must be >= 0"),
        ("horizon = [", r"is not valid TOML"),
    ],
)
def test_bad_toml(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(f, base=load_scenario("sine"))


def test_missing_file():
    with pytest.raises(ConfigError, match=r"config file 'nope.toml' does not exist"):
        load_config("nope.toml")


def test_unknown_scenario():
    with pytest.raises(ConfigError, match=r"scenario='square' is unknown; choose one of"):
        load_scenario("square")


@pytest.mark.parametrize(
    "changes, exc, match",
    [
        ({"horizon": -3}, ConfigError, r"horizon must be >= 1; got -3"),
        ({"horizon": 0}, ConfigError, r"horizon must be >= 1"),
        ({"horizon": 2.5}, ConfigError, r"horizon must be an integer"),
        ({"Ts": 0.0}, ConfigError, r"Ts must be > 0"),
        ({"duration": -1.0}, ConfigError, r"duration must be > 0"),
        ({"d_safe": -0.1}, ConfigError, r"d_safe must be >= 0"),
        ({"bounds.vx": [1.0, -1.0]}, ConfigError, r"bounds.vx: lo=1.0 > hi=-1.0"),
        ({"bounds.omega": [3.0, 2.0]}, ConfigError, r"bounds.omega: lo=3.0 > hi=2.0"),
        ({"weights.Q": [1.0, -1.0, 1.0]}, ConfigError, r"weights.Q must be positive semi-definite"),
        ({"solver.hessian": "newton"}, ConfigError, r"solver.hessian='newton' is not valid"),
        ({"solver.gradient": "ad"}, ConfigError, r"solver.gradient='ad' is not valid"),
        ({"controller.exchange": "random"}, ConfigError, r"controller.exchange='random'"),
        ({"reference.kind": "square"}, ConfigError, r"reference.kind='square' is unknown"),
        ({"graph.edges": [[2, 1], [3, 1], [4, 2]]}, GraphError,
         r"graph.edges: .*follower robot\(s\) \[5\] cannot reach the leader"),
        ({"graph.edges": [[2, 1], [3, 1], [4, 2], [5, 5]]}, GraphError, r"self loops"),
        ({"graph.adjacency": [[0, 0], [1, 0]]}, GraphError, r"graph.adjacency is 2x2 but the "
         r"formation has 5 robots"),
    ],
)
def test_bad_values_raise_naming_the_setting(changes, exc, match):
    with pytest.raises(exc, match=match) as info:
        load_scenario("circle").replace(**changes)
    assert type(info.value) is exc


def test_direct_construction_validates():
    with pytest.raises(ConfigError, match="horizon"):
        ScenarioConfig(horizon=-1)
    with pytest.raises(ConfigError, match="bounds.vy"):
        dmpc.BoundsConfig(vy=(2.0, 1.0))


def test_config_round_trips_through_a_dict():
    cfg = load_scenario("circle").replace(**{"solver.hessian": "gauss-newton"})
    again = dmpc.config_from_dict(cfg.to_dict(), base=ScenarioConfig())
    assert again == cfg
