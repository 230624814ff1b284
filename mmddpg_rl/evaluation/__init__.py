"""Robustness evaluation of a trained user policy (SPEC §4).

``evaluate(policy, env, protocol)`` plays the paper's grids with the policy alone and
deterministic, many episodes in lockstep on one batched MuJoCo engine (``physics``), and
returns one row per configuration; ``episode_frame`` gives the per-episode discounted costs
in long format.
See ``docs/evaluation.md`` for the seeding scheme and the measured speed.
"""

from .api import (
    DEFAULT_NUM_ENVS,
    across_seeds,
    calibration_costs,
    episode_frame,
    evaluate,
    plan_episodes,
    worst_case,
)
from .grids import (
    CALIBRATION_EPISODES,
    CALIBRATION_RESET_SEED,
    GAMMA,
    MISMATCH_DAMPING_SCALES,
    MISMATCH_GEAR_SCALES,
    PAPER_EPISODES,
    PAPER_PROTOCOLS,
    PROTOCOLS,
    PUSHER_FORCE_STDS,
    REACHER_FORCE_MEANS,
    REACHER_FORCE_STDS,
    as_task,
    config_columns,
    force_columns,
    protocol_grid,
)
from .rollout import LockstepRunner, discounted_cost, run_reference_episode
from .sampling import episode_draws, forces_from_draws, sample_forces

__all__ = [
    "CALIBRATION_EPISODES",
    "CALIBRATION_RESET_SEED",
    "DEFAULT_NUM_ENVS",
    "GAMMA",
    "LockstepRunner",
    "MISMATCH_DAMPING_SCALES",
    "MISMATCH_GEAR_SCALES",
    "PAPER_EPISODES",
    "PAPER_PROTOCOLS",
    "PROTOCOLS",
    "PUSHER_FORCE_STDS",
    "REACHER_FORCE_MEANS",
    "REACHER_FORCE_STDS",
    "across_seeds",
    "calibration_costs",
    "as_task",
    "config_columns",
    "force_columns",
    "discounted_cost",
    "episode_draws",
    "episode_frame",
    "evaluate",
    "forces_from_draws",
    "plan_episodes",
    "protocol_grid",
    "run_reference_episode",
    "sample_forces",
    "worst_case",
]
