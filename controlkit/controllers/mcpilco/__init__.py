"""MC-PILCO and MC-PILCO4PMS (policy search through GP particles)."""

from .config import MCPilcoConfig, PathSampling, PMSConfig, PolicyOptConfig, StallStop
from .rundir import load_policy
from .schedule import PlateauSchedule
from .trainer import MCPilco, MCPilcoResult, particle_rollout

__all__ = ["MCPilco", "MCPilcoConfig", "MCPilcoResult", "PMSConfig", "PathSampling", "PlateauSchedule",
           "PolicyOptConfig", "StallStop", "load_policy", "particle_rollout"]
