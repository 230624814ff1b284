"""Loss modules, one per algorithm (SPEC §3)."""

from .action_robust import ActionRobustLoss, ActionRobustMixing
from .common import CostLoss
from .ddpg import DDPGCostLoss
from .mmddpg import FractionalMinimaxLoss
from .rarl import RARLLoss

__all__ = [
    "ActionRobustLoss",
    "ActionRobustMixing",
    "CostLoss",
    "DDPGCostLoss",
    "FractionalMinimaxLoss",
    "RARLLoss",
]
