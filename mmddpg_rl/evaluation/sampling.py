"""Per-episode randomness of the evaluation: reset seeds and the constant external force.

Seeding scheme. Episode ``e`` of an evaluation with seed ``s`` owns one NumPy generator,
``default_rng(SeedSequence(s, spawn_key=(e,)))``, and draws from it, in this order:

1. the Gymnasium reset seed of the episode, an integer in [0, 2**31);
2. an angle ``theta ~ U[0, 2*pi)`` (the Reacher force direction ``u = (cos, sin)``);
3. three standard normals ``z`` (the force noise; Reacher uses the first two).

A configuration maps these draws to its force: Reacher ``w = m·u + sigma·z[:2]``
(so ``w ~ N(m·u, sigma²·I2)`` with u uniform on the unit circle), Pusher
``w = std ⊙ z`` (zero mean, per-axis std). The draws depend on ``(s, e)`` only, so every
number of the evaluation is a function of (seed, configuration, episode index) and never of
how episodes are batched or chunked. Because the draws do not depend on the configuration,
episode ``e`` starts from the same initial state and uses the same noise in every
configuration (and for every policy evaluated with the same seed): common random numbers,
which make differences between configurations and between algorithms less noisy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import bad_value
from .grids import as_task, config_columns

_MAX_RESET_SEED = 2**31
_NOISE_DIM = 3


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise bad_value("seed", seed, "an integer >= 0")
    return int(seed)


def episode_rng(seed: int, episode: int) -> np.random.Generator:
    """The generator that owns all randomness of episode ``episode`` under ``seed``."""
    sequence = np.random.SeedSequence(check_seed(seed), spawn_key=(int(episode),))
    return np.random.default_rng(sequence)


def episode_draws(
    seed: int, episodes: int | Sequence[int] | np.ndarray, noise_dim: int = _NOISE_DIM
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(reset_seeds [n] int64, angles [n], normals [n, 3])`` of the given episode indices.

    ``episodes`` is a count ``n`` (indices ``0..n-1``) or an explicit list of indices.
    """
    idx = np.arange(episodes) if np.ndim(episodes) == 0 else np.asarray(episodes, dtype=np.int64)
    reset_seeds = np.empty(len(idx), np.int64)
    angles = np.empty(len(idx), np.float64)
    # A force of more than 3 components draws more normals after the same first three
    # (the generator fills them in order), so the paper's tasks' draws never change.
    noise_dim = max(_NOISE_DIM, int(noise_dim))
    normals = np.empty((len(idx), noise_dim), np.float64)
    for j, e in enumerate(idx):
        rng = episode_rng(seed, int(e))
        reset_seeds[j] = rng.integers(0, _MAX_RESET_SEED)
        angles[j] = rng.uniform(0.0, 2.0 * np.pi)
        normals[j] = rng.standard_normal(noise_dim)
    return reset_seeds, angles, normals


def forces_from_draws(
    env: str, config: Mapping[str, float], angles: np.ndarray, normals: np.ndarray
) -> np.ndarray:
    """The constant force of each episode, ``[n, force_dim]`` newtons, for a disturbance config."""
    task = as_task(env)
    if task.disturbance.kind == "magnitude":
        m, sigma = float(config["mean_magnitude"]), float(config["std"])
        u = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        return m * u + sigma * normals[:, :2]
    std = np.array([config[c] for c in config_columns(task, "disturbance")], dtype=np.float64)
    return normals[:, : task.force_dim] * std


def sample_forces(
    env: str, config: Mapping[str, float], episodes: int, seed: int = 0
) -> np.ndarray:
    """The forces ``[episodes, force_dim]`` that ``evaluate`` applies for ``config``.

    Episode ``e``'s row is the force held constant during the whole of episode ``e``.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise bad_value("episodes", episodes, "an integer >= 1")

    _, angles, normals = episode_draws(seed, int(episodes), as_task(env).force_dim)
    return forces_from_draws(env, config, angles, normals)
