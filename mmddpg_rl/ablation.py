"""An ablation: one algorithm's variants (config overrides), each run as a study.

Variant ``v`` of ablation ``a`` is the study ``a-v`` (:mod:`mmddpg_rl.study`): its seeds
trained together and evaluated on both protocols, tagged, restartable from the store like
any study. The (variant, env) pieces run ``jobs`` at a time, each its own study call, and each
finished piece is exported at once (:mod:`mmddpg_rl.ablation_results`) so that nothing lives
only in the local store.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from .algorithms import REGISTRY
from .config import PROJECT_ROOT
from .envs import TASKS
from .errors import bad_value
from .run_tags import study_parent
from .runtime import check_torch_threads, resolve_torch_threads
from .study import run_study
from .tracking import ensure_experiment, tracking_uri


def study_name(cfg, variant: str) -> str:
    return f"{cfg.name}-{variant}"


def piece_config(cfg, variant: str, env: str):
    """The study config of one (variant, env) piece."""
    return OmegaConf.create({
        "name": study_name(cfg, variant), "envs": [env], "algos": [cfg.algorithm],
        "seeds": cfg.seeds, "seeds_together": True, "total_steps": cfg.total_steps,
        "eval_episodes": cfg.eval_episodes, "jobs": 1,
        # the pieces run `jobs` at a time: auto is each one's share of the cores
        "torch_threads": resolve_torch_threads(cfg.torch_threads, cfg.jobs, minimum=1),
        "train_overrides": [f"learning_starts={cfg.learning_starts}",
                            *cfg.variants[variant]],
        "dry_run": cfg.dry_run, "mlflow": OmegaConf.to_container(cfg.mlflow),
    })


def validate_ablation(cfg) -> None:
    if cfg.algorithm not in REGISTRY:
        raise bad_value("algorithm", cfg.algorithm, f"one of {sorted(REGISTRY)}")
    for env in cfg.envs:
        if env not in TASKS:
            raise bad_value("envs", list(cfg.envs), f"names from {sorted(TASKS)}")
    if not cfg.variants:
        raise bad_value("variants", cfg.variants, "a non-empty mapping name -> overrides")
    for name, overrides in cfg.variants.items():
        if not name.replace("_", "").replace(".", "").replace("-", "").isalnum():
            raise bad_value("variants", name, "names of letters, digits, '_', '-', '.'")
        if not all(isinstance(o, str) and "=" in o for o in overrides):
            raise bad_value(f"variants.{name}", list(overrides), "a list of key=value overrides")
    for key in ("seeds", "total_steps", "jobs"):
        if not isinstance(cfg[key], int) or cfg[key] < 1:
            raise bad_value(key, cfg[key], "an integer >= 1")
    check_torch_threads(cfg.torch_threads, minimum=1)
    if not isinstance(cfg.learning_starts, int) or not 0 <= cfg.learning_starts <= cfg.total_steps:
        raise bad_value("learning_starts", cfg.learning_starts,
                        f"an integer in [0, total_steps={cfg.total_steps}]")


def run_ablation(cfg, log_dir: Path, export=None) -> list[tuple[str, str]]:
    """Train and evaluate every (variant, env) piece not yet done; ``export(variant, env)``
    after each finished piece. Returns the pieces that failed."""
    validate_ablation(cfg)
    pieces = [(v, e) for v in cfg.variants for e in cfg.envs]
    if not cfg.dry_run:  # each variant's study parent made once, before its pieces race to
        _make_parents(cfg)
    failed = []

    def one(item):
        variant, env = item
        start = time.time()
        print(f"{cfg.name}: {variant} on {env} ...", flush=True)
        try:
            run_study(piece_config(cfg, variant, env), log_dir / f"{variant}-{env}")
            if export is not None and not cfg.dry_run:
                export(variant, env)
        except Exception as err:  # one failed piece must not stop the others
            print(f"{cfg.name}: {variant} on {env} FAILED: {err}", flush=True)
            failed.append(item)
            return
        print(f"{cfg.name}: {variant} on {env} done in {time.time() - start:.0f}s", flush=True)

    with ThreadPoolExecutor(max_workers=cfg.jobs) as pool:
        list(pool.map(one, pieces))
    return failed


def _make_parents(cfg) -> None:
    uri = tracking_uri(cfg.mlflow.tracking_uri)
    exp_id = ensure_experiment(uri, cfg.mlflow.experiment)
    client = MlflowClient(tracking_uri=uri)
    for variant in cfg.variants:
        study_parent(client, exp_id, study_name(cfg, variant))


def results_dir(cfg) -> Path:
    out = Path(cfg.output_dir) if cfg.output_dir else PROJECT_ROOT / "results" / "ablations" / cfg.name
    return out
