"""The algorithms, one module each, and the registry every list of algorithms comes from.

Importing this package registers them, in this order (the study's and reports' order).
"""

from . import ddpg, mmddpg, rarl, action_robust, td3  # noqa: F401  (registrations)
from .base import (REGISTRY, Algorithm, Parts, get_algorithm, paper_algorithms, params_of,
                   register, report_order, user_actor_for)

__all__ = ["REGISTRY", "Algorithm", "Parts", "get_algorithm", "paper_algorithms", "params_of",
           "register", "report_order", "user_actor_for"]
