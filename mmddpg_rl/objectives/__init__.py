"""Loss modules, one per algorithm (SPEC §3)."""

from .action_robust import ActionRobustLoss, ActionRobustMixing
from .adversary import ForceAdversaryLoss
from .common import CostLoss
from .ddpg import DDPGCostLoss
from .mmddpg import FractionalMinimaxLoss
from .rarl import RARLLoss
from .td3 import TD3CostLoss
from .target_update import FusedSoftUpdate

__all__ = [
    "ActionRobustLoss",
    "ActionRobustMixing",
    "CostLoss",
    "DDPGCostLoss",
    "ForceAdversaryLoss",
    "FractionalMinimaxLoss",
    "FusedSoftUpdate",
    "RARLLoss",
    "TD3CostLoss",
]
