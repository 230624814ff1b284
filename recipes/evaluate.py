"""Evaluate a trained run on the paper's protocols and store the results in its MLflow run.

`python recipes/evaluate.py run_id=<id>` (or `checkpoint=<dir>`, or a published policy:
`bundle=results/paper run=reacher/mmddpg/seed0`); `protocols=[mismatch]`,
`episodes=50` for a quicker look; `protocols=[attack]` for the trained attacker
(`attack.bounds=[1.0,5.0]`, `attack.steps=...`, docs/attack.md).
"""

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.run_evaluation import (evaluate_policy, evaluate_tracked_run, resolve_policy,
                                      run_env)
from mmddpg_rl.runtime import apply_torch_threads_noted
from published import published  # recipes/published.py

register_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    try:
        apply_torch_threads_noted(cfg.torch_threads)
        out_dir = cfg.output_dir or HydraConfig.get().runtime.output_dir
        settings = dict(protocols=list(cfg.protocols), episodes=cfg.episodes, seed=cfg.seed,
                        num_envs=cfg.num_envs, progress=cfg.progress,
                        attack=OmegaConf.to_container(cfg.attack))
        if cfg.bundle is not None:  # a published policy: its own files, no run to log to
            if cfg.run_id is not None or cfg.checkpoint is not None:
                raise ConfigError("give one of run_id=, checkpoint= or bundle= (with run=)")
            actor, env_cfg, label = published(cfg.bundle, cfg.run)
            _, metrics = evaluate_policy(actor, run_env(env_cfg), out_dir=out_dir,
                                         label=label, **settings)
            run_id = None
        else:
            actor, meta = resolve_policy(run_id=cfg.run_id, checkpoint=cfg.checkpoint,
                                         uri=cfg.mlflow.tracking_uri)
            _, metrics, run_id = evaluate_tracked_run(
                actor, meta, uri=cfg.mlflow.tracking_uri, out_dir=out_dir, **settings)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    for key in sorted(k for k in metrics if k.endswith("_cost")
                      and (k.count("/") == 2 or k.startswith("eval/attack/"))):
        print(f"{key}: {metrics[key]:.3f}")
    where = (f"run {run_id}" if run_id else "local files only (a published policy)"
             if cfg.bundle is not None else "local files only (run not in this store)")
    print(f"results in {out_dir}; logged to {where}")


if __name__ == "__main__":
    main()
