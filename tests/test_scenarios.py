"""Scenarios: the registry, building, settings from tables, and model mismatch."""

import numpy as np
import pytest

from controlkit.core import (
    ConfigError,
    Scenario,
    SuccessCriterion,
    TrackingSuccess,
    UnknownNameError,
    available_scenarios,
    load_scenario,
    register_scenario,
    scenario_from_dict,
)
from controlkit.scenarios import build


def test_every_registered_scenario_builds_with_one_name_everywhere():
    names = available_scenarios()
    assert {"qube/balance", "ur5/tracking", "mcpilco-cartpole/swing-up"} <= set(names)
    for n in names:
        b = build(n)
        assert b.scenario.name == n
        assert b.task.dt == pytest.approx(b.sim.dt) and b.task.nx == b.sim.nx
        assert b.task.success is not None
        assert n.split("/")[0] == b.plant.name  # the plant's name is its registry key
        if not b.sim.measurement.is_full_state:
            assert b.estimator() is not None


def test_partial_measurement_needs_an_estimator_and_names_are_checked():
    sc = load_scenario("mcpilco-cartpole/balance")
    with pytest.raises(ConfigError, match="name an estimator"):
        build(sc.replace(measured=("p", "theta")))
    with pytest.raises(UnknownNameError, match="theta"):
        build(sc.replace(measured=("p", "tehta")))
    with pytest.raises(UnknownNameError, match="mcpilco-cartpole"):
        build(sc.replace(plant="mcpilco-cartpol"))
    with pytest.raises(UnknownNameError, match="kalman"):
        sc.replace(estimator="ekf")
    with pytest.raises(ConfigError, match="own integrator"):
        build(load_scenario("ur5/tracking").replace(scheme="rk4"))
    with pytest.raises(UnknownNameError, match="qube/balance"):
        load_scenario("qube/balanse")


def test_plant_changes_change_the_simulated_plant_not_the_nominal_one():
    sc = load_scenario("mcpilco-cartpole/balance")
    heavy = build(sc.replace(name="heavy", plant_changes={"pole_mass": 0.75}))
    nominal = build(sc)
    assert heavy.plant.params.pole_mass == 0.5 and nominal.plant.params.pole_mass == 0.5
    assert heavy.sim.plant.params.pole_mass == 0.75
    x, u = np.array([0.0, 0.0, 3.0, 0.0]), np.array([1.0])
    assert not np.allclose(heavy.sim.step(x, u), nominal.sim.step(x, u))


def test_scenario_from_a_table_and_back():
    base = load_scenario("qube/balance")
    sc = scenario_from_dict({"name": "qube/noisy", "noise_std": 1e-3, "dt": 0.02, "substeps": 4,
                             "success": {"kind": "angle", "angle": "alpha", "angle_tol_deg": 5.0}}, base=base)
    b = build(sc)
    assert b.sim.dt == 0.02 and b.sim.spec.substeps == 4 and b.task.n_steps == 150
    assert b.task.success == SuccessCriterion(angle="alpha", angle_tol_deg=5.0)
    d = sc.to_dict()
    assert d["success"]["kind"] == "angle" and d["noise_std"] == 1e-3
    tr = scenario_from_dict({"name": "t", "plant": "ur5", "task": "ur5/tracking",
                             "success": {"kind": "tracking", "states": ["elbow"], "tol": 0.2}})
    assert tr.success == TrackingSuccess(states=("elbow",), tol=0.2)
    q = {"name": "x", "plant": "qube", "task": "qube/balance"}
    bad_tables = [({"name": "x", "plant": "qube"}, "needs"), ({**q, "noise": 1}, "unknown key"),
                  ({**q, "plant": 3}, "string"), ({**q, "success": {"kind": "angle", "tol": 1}}, "unknown success key")]
    for bad, match in bad_tables:
        with pytest.raises(ConfigError, match=match):
            scenario_from_dict(bad)


def test_runtime_registration_and_name_checks():
    register_scenario("test/renamed", lambda: Scenario(name="other", plant="qube", task="qube/balance"))
    with pytest.raises(ConfigError, match="one name per scenario"):
        load_scenario("test/renamed")
    register_scenario("test/qube", lambda: Scenario(name="test/qube", plant="qube", task="qube/balance"))
    assert "test/qube" in available_scenarios()
    assert build("test/qube").task.name == "qube/balance"


def test_one_plant_registry_the_entry_points():
    """Every plant is found under its own name through the entry points; the package keeps no second table."""
    import plants
    from controlkit.core import available_plants, load_plant

    assert not hasattr(plants, "REGISTRY")
    for name in available_plants():
        cls = load_plant(name)
        assert cls.name == name
        assert type(plants.make_plant(name)) is cls


def test_regulation_success_by_hand_and_from_a_table():
    from controlkit.core import RegulationSuccess

    rule = RegulationSuccess(states=("x", "y"), tol=0.01, window=0.2)
    t = np.arange(11) * 0.1
    X = np.zeros((11, 2, 3))
    X[:, 1, 0] = 0.02  # particle 1 stays 2 cm off in x
    X[:7, 0, 1] = 0.05  # particle 0 arrives at t = 0.7
    assert rule.condition(t, X, ["x", "y", "v"]).shape == (11, 2)
    assert rule._ok(t, X, ["x", "y", "v"]).tolist() == [True, False]
    assert RegulationSuccess(states=("x",), tol=0.01, setpoint=(0.02,), window=0.2)._ok(t, X, ["x", "y", "v"])[1]
    with pytest.raises(ConfigError, match="set points"):
        RegulationSuccess(states=("x", "y"), tol=0.01, setpoint=(0.0,))
    with pytest.raises(ConfigError, match="finite"):
        RegulationSuccess(states=("x",), tol=0.01, setpoint=(float("inf"),))
    with pytest.raises(ConfigError, match="tol"):
        RegulationSuccess(states=("x",), tol=float("nan"))
    with pytest.raises(UnknownNameError, match="v"):
        rule.condition(t, X, ["x", "q", "v"])
    sc = scenario_from_dict({"name": "bb", "plant": "ball-balancer", "task": "ball-balancer/stabilize",
                             "success": {"kind": "regulation", "states": ["x", "y"], "tol": 0.02}})
    assert sc.success == RegulationSuccess(states=("x", "y"), tol=0.02)
    assert sc.to_dict()["success"]["kind"] == "regulation"
