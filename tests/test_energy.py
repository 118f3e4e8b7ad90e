"""Energy swing-up + LQR: the pendulum energy, the pumping direction, a closed-loop swing-up."""

import numpy as np
import pytest

from controlkit.controllers.energy import EnergySwingUp, pendulum_indices
from controlkit.controllers.registry import load_controller
from controlkit.core import DiscretizationSpec, load_scenario
from controlkit.metrics import evaluate
from controlkit.rollout import rollout
from controlkit.scenarios import build


@pytest.fixture(scope="module")
def swing():
    return build(load_scenario("mcpilco-cartpole/swing-up").replace(name="s5", task_kwargs={"duration": 5.0}))


def _controller(b):
    return load_controller("energy-lqr").build({})(b.plant, b.sim, b.task, np.random.default_rng(0))


def test_pendulum_energy_is_the_pole_energy_in_the_cart_frame(swing):
    c = _controller(swing)
    P = swing.plant.params
    m, l, g = P.pole_mass, P.pole_length, P.gravity
    for x in ([0.3, 1.7, 0.4, -2.0], [0.0, -0.5, 3.0, 1.0]):
        Ep, _ = (float(v) for v in c._f(np.array(x), 0.0))
        assert Ep == pytest.approx(0.5 * m * l**2 / 3 * x[3] ** 2 - m * g * l / 2 * np.cos(x[2]), rel=1e-12)
    assert c.E_up == pytest.approx(m * g * l / 2) and c.E_down == pytest.approx(-m * g * l / 2)


def test_the_pumping_input_raises_the_pole_energy_more_than_its_opposite(swing):
    c = _controller(swing)
    F = swing.plant.discretize(DiscretizationSpec(dt=1e-3, scheme="rk4", substeps=1))
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = np.array([0.0, rng.normal(), rng.uniform(-2.5, 2.5), rng.normal(scale=3)])
        c.reset()
        Ep, s = (float(v) for v in c._f(x, 0.0))
        if abs(s) < 1e-2 or Ep > c.E_up:
            continue
        u = c.u_max * np.sign(s)
        gain = float(c._f(np.asarray(F(x, u)).ravel(), 0.0)[0]) - float(c._f(np.asarray(F(x, -u)).ravel(), 0.0)[0])
        assert gain > 0
        # the symbolic ∂Ė/∂u against a finite difference of Ė = ∇E·f in u
        h = 1e-6
        Edot = [float(c._fdot(x, v)) for v in (1.0 + h, 1.0 - h)]
        assert (Edot[0] - Edot[1]) / (2 * h) == pytest.approx(s, rel=1e-5, abs=1e-9)


def test_energy_lqr_swings_up_and_holds_the_cartpole(swing):
    c = _controller(swing)
    for seed in range(2):
        tr = rollout(swing.sim, c, swing.task, seed=seed, rng=np.random.default_rng(seed))
        assert evaluate(tr, swing.task, ["success"])["success"] == 1.0
        assert tr.info["balancing"][-20:].all() and not tr.info["balancing"][:5].any()


def test_indices_come_from_the_equilibria_and_the_kind_refuses_other_plants():
    assert pendulum_indices(build("qube/swing-up").plant) == (0, 2, 1)
    assert pendulum_indices(build("quanser-cartpole/swing-up").plant) == (0, 2, 1)
    bb = build("ball-balancer/stabilize")
    assert "one input" in load_controller("energy-lqr").build({}).check(bb.plant, bb.sim, bb.task)
    ur5 = build("ur5/tracking")
    assert "CasADi plant" in load_controller("energy-lqr").build({}).check(ur5.plant, ur5.sim, ur5.task)


def test_energy_swing_up_needs_a_pendulum(swing):
    from controlkit.testing import DoubleIntegrator

    with pytest.raises(Exception, match="one input"):
        EnergySwingUp(build("ball-balancer/stabilize").plant, None, base=0, base_velocity=1, angle=2, u_max=1.0)
    with pytest.raises(Exception, match="'down' and 'up'"):
        EnergySwingUp(DoubleIntegrator(), None, base=0, base_velocity=1, angle=0, u_max=1.0)


def test_energy_swing_up_checks_its_indices(swing):
    with pytest.raises(Exception, match="angle=7"):
        EnergySwingUp(swing.plant, None, base=0, base_velocity=1, angle=7, u_max=10.0)
    with pytest.raises(Exception, match="three different"):
        EnergySwingUp(swing.plant, None, base=0, base_velocity=0, angle=2, u_max=10.0)
