"""A torch policy as a numpy controller (deployment: eval mode, no dropout, no gradients)."""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray

__all__ = ["PolicyController"]


class PolicyController:
    """Wraps a torch policy ``policy(x (P, nx), k) -> u (P, nu)`` for `rollout`.

    Args:
        policy: The policy module.
        dt: Control period [s] (turns t into the step index k).
    """

    def __init__(self, policy: torch.nn.Module, dt: float) -> None:
        self.policy, self.dt = policy, float(dt)

    def reset(self, *, seed: int | None = None) -> None:
        """Policies are stateless; set eval mode (dropout off)."""
        self.policy.eval()

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Input (nu,)."""
        self.policy.eval()
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(x_hat, dtype=np.float64)).reshape(1, -1)
            return self.policy(x, round(t / self.dt))[0].numpy().astype(np.float64)
