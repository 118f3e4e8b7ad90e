"""Neural-network ensemble dynamics: learns a known map, grows uncertain off data, round-trips."""

import numpy as np
import pytest
import torch

from controlkit.core import DiscretizationSpec, NonFiniteError
from controlkit.models import EnsembleConfig, EnsembleDynamicsModel, rollout_samples
from controlkit.testing import DoubleIntegrator


def _data(n=400, seed=0):
    plant = DoubleIntegrator()
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 2))
    U = rng.uniform(-1, 1, (n, 1))
    Xn = plant.step_batch(X, U, DiscretizationSpec(dt=0.1, scheme="rk4"))
    return plant, X, U, Xn


def test_learns_the_double_integrator_map_and_is_uncertain_off_data():
    plant, X, U, Xn = _data()
    m = EnsembleDynamicsModel(plant.states, 1, EnsembleConfig(n_members=4, hidden=(32, 32), epochs=150)).fit(X, U, Xn)
    _, Xt, Ut, Xnt = _data(200, seed=1)
    mean, _ = m.predict(torch.tensor(Xt), torch.tensor(Ut))
    err = np.sqrt(np.mean((mean.numpy() - Xnt) ** 2, 0))
    spread = np.std(Xnt - Xt, 0)
    assert np.all(err < 0.1 * spread), (err, spread)
    _, var_in = m.predict(torch.zeros(1, 2, dtype=torch.float64), torch.zeros(1, 1, dtype=torch.float64))
    _, var_out = m.predict(torch.full((1, 2), 6.0, dtype=torch.float64), torch.full((1, 1), 6.0, dtype=torch.float64))
    assert float(var_out.sum()) > 10 * float(var_in.sum())


def test_gradcheck_and_rollout():
    plant, X, U, Xn = _data(60)
    m = EnsembleDynamicsModel(plant.states, 1, EnsembleConfig(n_members=2, hidden=(8,), epochs=5, activation="tanh"))
    m.fit(X, U, Xn)
    x = torch.tensor(X[:4], requires_grad=True)
    u = torch.tensor(U[:4], requires_grad=True)
    eps = torch.randn(4, 2, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda a, b: m.sample(a, b, eps), (x, u))
    out = rollout_samples(m, torch.tensor(X[:10]), U[:5], 5, torch.Generator().manual_seed(0))
    assert out.shape == (6, 10, 2)


def test_save_load_and_errors(tmp_path):
    plant, X, U, Xn = _data(80)
    m = EnsembleDynamicsModel(plant.states, 1, EnsembleConfig(n_members=3, hidden=(16,), epochs=3)).fit(X, U, Xn)
    m.save(tmp_path / "ens")
    back = EnsembleDynamicsModel.load(tmp_path / "ens")
    x, u = torch.tensor(X[:5]), torch.tensor(U[:5])
    for a, b in zip(m.predict(x, u), back.predict(x, u)):
        torch.testing.assert_close(a, b)
    bad = X.copy()
    bad[0, 0] = np.inf
    with pytest.raises(NonFiniteError):
        m.fit(bad, U, Xn)
    with pytest.raises(RuntimeError, match="not fitted"):
        EnsembleDynamicsModel(plant.states, 1).predict(x, u)
    with pytest.raises(ValueError, match="hidden"):
        EnsembleConfig(hidden=())
