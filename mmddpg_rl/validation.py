"""The train config's checks (``recipes/train.py``): every value that cannot work is one
``ConfigError`` line, before anything is built.

Above the schemas (:mod:`mmddpg_rl.config`) and the algorithm registry: the env is checked
against its MuJoCo model, the algorithm's keys by its own schema, the store's URI by
:mod:`mmddpg_rl.tracking`.
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import ListConfig

from .algorithms import get_algorithm
from .envs import check_env_config
from .errors import bad_value, check_positive
from .runtime import check_matmul_precision, check_torch_threads, resolve_device
from .tracking import check_tracking_uri, tracking_uri


def validate(cfg) -> None:
    """Raise ``ConfigError`` for any value that cannot work, before anything is built."""
    check_env_config(cfg.env)
    algo = get_algorithm(cfg.algo.name)
    for key in ("total_steps", "batch_size", "buffer_size", "checkpoint_every", "log_every",
                "updates_per_step", "keep_checkpoints"):
        check_positive(key, cfg[key], integer=True)
    if not isinstance(cfg.learning_starts, int) or cfg.learning_starts < 0:
        raise bad_value("learning_starts", cfg.learning_starts, "an integer >= 0")
    if cfg.learning_starts > cfg.total_steps:
        raise bad_value("learning_starts", cfg.learning_starts,
                        f"at most total_steps={cfg.total_steps}")
    if cfg.batch_size > cfg.buffer_size:
        raise bad_value("batch_size", cfg.batch_size, f"at most buffer_size={cfg.buffer_size}")
    if not isinstance(cfg.seed, int) or cfg.seed < 0:
        raise bad_value("seed", cfg.seed, "an integer >= 0")
    if cfg.get("seeds") is not None:
        seeds = list(cfg.seeds)
        if not seeds or any(not isinstance(s, int) or s < 0 for s in seeds) or (
                len(set(seeds)) != len(seeds)):
            raise bad_value("seeds", seeds, "a non-empty list of distinct integers >= 0")
        if cfg.resume is not None and not isinstance(cfg.resume, ListConfig | list):
            raise bad_value("seeds", seeds, "null with resume= (a checkpoint resumes one seed)")
    keep = cfg.get("keep_artifact_checkpoints")
    if keep is not None and (isinstance(keep, bool) or not isinstance(keep, int) or keep < 0):
        raise bad_value("keep_artifact_checkpoints", keep,
                        "an integer >= 0 (0: only final), or null (= keep_checkpoints)")
    check_torch_threads(cfg.torch_threads)
    if cfg.progress not in ("auto", "bar", "log", "none"):
        raise bad_value("progress", cfg.progress, "one of auto, bar, log, none")
    resolve_device(cfg.device)
    check_matmul_precision(cfg.matmul_precision)
    check_tracking_uri(tracking_uri(cfg.mlflow.tracking_uri))
    algo.config.check(cfg.algo)
    for key in ("gear_scale", "damping_scale", "mass_scale", "friction_scale"):
        check_positive(f"env.{key}", cfg.env.get(key, 1.0))
    if cfg.eval_episodes is not None:
        check_positive("eval_episodes", cfg.eval_episodes, integer=True)
    resume = cfg.resume
    paths = list(resume) if isinstance(resume, ListConfig | list) else [resume]
    if resume is not None and (not paths or any(
            not isinstance(p, str) or not Path(p).exists() for p in paths)):
        raise bad_value("resume", resume if isinstance(resume, str) else list(resume),
                        "an existing checkpoint directory, or a list of them (seeds trained "
                        "together)")


__all__ = ["validate"]
