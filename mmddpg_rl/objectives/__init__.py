"""Loss modules, one per algorithm (SPEC §3)."""

from .common import CostLoss
from .ddpg import DDPGCostLoss
from .mmddpg import FractionalMinimaxLoss

__all__ = ["CostLoss", "DDPGCostLoss", "FractionalMinimaxLoss"]
