"""plants: the physics of the reference plants (CasADi), their standard tasks and gym environments.

Importing this package registers the gymnasium environments (``controlkit/Qube-v0``, ...).
The plants are registered once, as ``controlkit.plants`` entry points (``pyproject.toml``); the CLI
and ``controlkit.core.make_plant`` find them there, so ``controlkit`` never imports this package.
"""

from __future__ import annotations

from . import ball_balancer, mcpilco_cartpole, mujoco_cartpole, quanser_cartpole, qube, ur5
from .ball_balancer import BallBalancer, BallBalancerParams
from .envs import ENV_IDS, register_envs
from .mcpilco_cartpole import MCPilcoCartPole, MCPilcoCartPoleParams
from .mujoco_cartpole import MujocoCartPole, MujocoCartPoleODE
from .quanser_cartpole import QuanserCartPole, QuanserCartPoleParams
from .qube import Qube, QubeParams
from .ur5 import UR5


def make_plant(name: str, variant: str | None = None, **param_changes: float):
    """Instantiate a plant by its registered name (``"qube"``, ``"quanser-cartpole"`` with ``variant="long"``).

    The one registry is the ``controlkit.plants`` entry-point group (`controlkit.core.make_plant`).
    """
    from controlkit.core import make_plant as _make

    return _make(name, variant, **param_changes)


register_envs()

__all__ = [
    "ENV_IDS",
    "UR5",
    "BallBalancer",
    "BallBalancerParams",
    "MCPilcoCartPole",
    "MCPilcoCartPoleParams",
    "MujocoCartPole",
    "MujocoCartPoleODE",
    "QuanserCartPole",
    "QuanserCartPoleParams",
    "Qube",
    "QubeParams",
    "ball_balancer",
    "make_plant",
    "mcpilco_cartpole",
    "mujoco_cartpole",
    "quanser_cartpole",
    "qube",
    "ur5",
]
