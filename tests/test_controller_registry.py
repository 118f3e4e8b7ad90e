"""Controller kinds: weights from the task's cost, fit checks, settings."""

import numpy as np
import pytest

import plants
from controlkit.controllers import LQR
from controlkit.controllers.registry import available_controllers, cost_weights, load_controller
from controlkit.core import ConfigError, DiscretizationSpec, UnknownNameError
from controlkit.scenarios import build


def test_cost_weights_are_the_analytic_hessian_of_the_saturating_cost():
    task = plants.mcpilco_cartpole.balance_task()
    x, u = np.array([0.0, 0.0, np.pi, 0.0]), np.zeros(1)
    Q, R = cost_weights(task, x, u)
    # c = 1 - exp(-(p/1)^2 - ((|θ| - π)/3)^2): at the target the Hessian is diag(2/1², 0, 2/3², 0), no input term
    np.testing.assert_allclose(Q, np.diag([2.0, 0.0, 2.0 / 9.0, 0.0]), atol=1e-12)
    np.testing.assert_allclose(R, np.zeros((1, 1)), atol=1e-15)


def test_lqr_kind_is_lqr_from_plant_with_the_cost_weights():
    b = build("mcpilco-cartpole/balance")
    ctrl = load_controller("lqr").build()(b.plant, b.sim, b.task, np.random.default_rng(0))
    x_eq, u_eq = b.plant.equilibria()["up"]
    Q = np.diag([2.0, 0.0, 2.0 / 9.0, 0.0]) + 1e-6 * 2.0 * np.eye(4)  # the Hessian and the q_floor
    ref = LQR.from_plant(b.plant, x_eq, u_eq, Q, 0.1 * 2.0 * np.eye(1), DiscretizationSpec(dt=0.05, substeps=4))
    np.testing.assert_allclose(ctrl.K, ref.K, rtol=1e-10)
    assert np.all(np.abs(ctrl.closed_loop_poles) < 1)
    cheap = load_controller("lqr").build({"r": 1e-3})(b.plant, b.sim, b.task, None)
    assert np.abs(cheap.K).max() > np.abs(ctrl.K).max()  # a cheaper input: a stiffer gain


def test_checks_and_settings():
    ur5 = build("ur5/tracking")
    qube = build("qube/balance")
    assert "CasADi plant" in load_controller("lqr").build().check(ur5.plant, ur5.sim, ur5.task)
    assert "tracking task" in load_controller("pd").build().check(qube.plant, qube.sim, qube.task)
    assert load_controller("computed-torque").build().check(ur5.plant, ur5.sim, ur5.task) is None
    swing = build("qube/swing-up")
    assert load_controller("lqr").build().check(swing.plant, swing.sim, swing.task) is None
    with pytest.raises(ConfigError, match="unknown setting"):
        load_controller("lqr").build({"gain": 1})
    with pytest.raises(UnknownNameError, match="computed-torque"):
        load_controller("computed_torque")
    assert {"lqr", "zero", "pd", "computed-torque", "mcpilco"} <= set(available_controllers())


def test_ball_balancer_lqr_needs_a_state_floor_and_then_centres_the_ball():
    """The reward leaves the hidden plate angles unweighted: the default floor is refused with the fix named;
    with q_floor = 1e-3 the ball ends within 1 cm of the centre (the scenario's success rule)."""
    import numpy as np
    import pytest

    from controlkit.controllers.registry import load_controller
    from controlkit.core import SolverError
    from controlkit.rollout import rollout
    from controlkit.scenarios import build

    b = build("ball-balancer/stabilize")
    kind = load_controller("lqr")
    with pytest.raises(SolverError, match="q_floor"):
        kind.build({**kind.defaults})(b.plant, b.sim, b.task, np.random.default_rng(0))
    lqr = kind.build({**kind.defaults, "q_floor": 1e-3})(b.plant, b.sim, b.task, np.random.default_rng(0))
    tr = rollout(b.sim, lqr, b.task, rng=np.random.default_rng(0))
    assert b.task.success(tr) and np.all(np.abs(tr.x[-1, 2:4]) < 0.01)


def test_every_builtin_kind_is_declared_beside_its_controller_and_loads():
    from controlkit.controllers.registry import BUILTIN, CONTROLLERS

    assert set(BUILTIN) <= set(CONTROLLERS)
    for name in BUILTIN:
        kind = CONTROLLERS[name]
        assert kind.name == name and kind.make.__module__ == BUILTIN[name].split(":")[0]


def test_a_kinds_defaults_are_its_controllers_own():
    """One default per setting: the kinds take their controllers' config defaults, nothing of their own."""
    import inspect

    from controlkit.controllers.mpc import NMPC, NMPCConfig
    from controlkit.controllers.rl.learner import SB3Learner
    from controlkit.controllers.sampling.learned import LearnedMPCConfig

    b = build("mcpilco-cartpole/balance")
    nmpc = load_controller("nmpc").build({})(b.plant, b.sim, b.task, np.random.default_rng(0))
    assert isinstance(nmpc, NMPC) and nmpc.config == NMPCConfig()
    sig = {k: p.default for k, p in inspect.signature(SB3Learner).parameters.items() if k != "algorithm"}
    for name in ("ppo", "trpo"):
        assert load_controller(name).defaults == {k: ({} if v is None and k.endswith("kwargs") else v)
                                                   for k, v in sig.items()}
    assert load_controller("sac").defaults["n_envs"] == 1  # SAC's one documented difference
    learned = load_controller("learned-mpc").defaults
    cfg = LearnedMPCConfig()
    assert all(learned[k] == getattr(cfg, k) for k in learned if k != "ensemble")
