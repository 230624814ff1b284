"""Which config a resumed run continues with.

A resumed run takes its checkpoint's config; only the keys given on the command line for
that attempt and listed in :data:`RESUME_OVERRIDABLE` may change, anything else is an error.
Seeds trained together resume from their checkpoints, which must be distinct seeds of one
config at one step.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable

from omegaconf import DictConfig, OmegaConf, open_dict

from .errors import ConfigError, bad_value

# Settings a resumed run may change; everything else comes from the checkpoint's config.
RESUME_OVERRIDABLE = ("total_steps", "progress", "torch_threads", "log_every",
                      "checkpoint_every", "keep_checkpoints", "keep_artifact_checkpoints",
                      "evaluate_at_end", "eval_episodes")


def merge_resume_config(cfg: DictConfig, stored: dict, explicit: Iterable[str]) -> DictConfig:
    """The checkpoint's config, with the settings the user set explicitly for this attempt.

    A checkpoint whose config lacks a key this version has was written by an older version:
    refused in one line naming the keys (no defaults are guessed for it)."""
    missing = _missing_keys(cfg, stored)
    if missing:
        raise bad_value("resume", cfg.resume,
                        f"a checkpoint of this version of mmddpg_rl: its config lacks "
                        f"{missing}, so an older version wrote it (resume it with that code)")
    merged = OmegaConf.create(stored)
    merged.resume = cfg.resume
    for key in explicit:
        key = key.lstrip("+~")
        if key in ("resume", "hydra") or key.startswith("hydra."):
            continue
        if key not in RESUME_OVERRIDABLE:
            if OmegaConf.select(cfg, key) != OmegaConf.select(merged, key):
                raise ConfigError(
                    f"{key}={OmegaConf.select(cfg, key)!r} cannot change on resume (the run "
                    f"has {OmegaConf.select(merged, key)!r}); only {list(RESUME_OVERRIDABLE)} can"
                )
            continue
        merged[key] = cfg[key]
    return merged


def _missing_keys(cfg: DictConfig, stored: dict) -> list[str]:
    """This version's config keys that ``stored`` lacks: top-level ones, and those of the
    ``env`` and ``algo`` groups when they are the checkpoint's env and algo."""
    missing = [k for k in cfg if k not in stored]
    for group in ("env", "algo"):
        have = stored.get(group)
        if isinstance(have, dict) and have.get("name") == cfg[group].get("name"):
            missing += [f"{group}.{k}" for k in cfg[group] if k not in have]
    return missing


def merge_batch_resume(cfg: DictConfig, metas: list[dict], explicit) -> DictConfig:
    """The batch's config from its seeds' checkpoints (which must be one batch at one step)."""
    stored = [OmegaConf.create(m["config"]) for m in metas]
    seeds = [int(c.seed) for c in stored]

    def rest(c):
        c = OmegaConf.to_container(c)
        for key in ("seed", "seeds", "resume"):
            c.pop(key, None)
        return c

    if any(rest(c) != rest(stored[0]) for c in stored) or len(set(seeds)) != len(seeds):
        raise bad_value("resume", list(cfg.resume),
                        "checkpoints of distinct seeds of one (env, algo) with one config")
    steps = {m["counters"]["step"] for m in metas}
    if len(steps) != 1:
        raise bad_value("resume", list(cfg.resume),
                        f"checkpoints at one step (these are at {sorted(steps)})")
    merged = merge_resume_config(cfg, metas[0]["config"], [k for k in explicit
                                                           if k.lstrip("+~") != "seed"])
    with open_dict(merged):
        merged.seed, merged.seeds = seeds[0], seeds
    return merged


def one_seed(cfg: DictConfig, seed: int) -> DictConfig:
    """The config of the lone run with ``seed`` (``seeds`` = null)."""
    one = copy.deepcopy(cfg)
    with open_dict(one):
        one.seed, one.seeds = int(seed), None
    return one
