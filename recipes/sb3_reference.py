"""Stable-Baselines3's DDPG and TD3 as the reference for a bundle's DDPG and TD3 runs
(issue 31 item 1): `python recipes/sb3_reference.py bundle=results/rarl_tasks` trains SB3
with each bundled run's own settings and seed number (`jobs` at once; a finished run is kept,
so running it again resumes), plays it on the run's reference episodes and writes the
comparison beside the runs. `steps=[report]` rebuilds the comparison alone. See
mmddpg_rl/sb3_reference.py.
"""

import sys

import hydra
from omegaconf import DictConfig

from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError, bad_value
from mmddpg_rl.sb3_reference import train_references, write_reference_report

register_configs()
STEPS = ("train", "report")


@hydra.main(version_base="1.3", config_path="../conf", config_name="sb3_reference")
def main(cfg: DictConfig) -> None:
    try:
        if not cfg.steps or any(s not in STEPS for s in cfg.steps):
            raise bad_value("steps", list(cfg.steps), f"a non-empty list of {list(STEPS)}")
        if isinstance(cfg.jobs, bool) or not isinstance(cfg.jobs, int) or cfg.jobs < 1:
            raise bad_value("jobs", cfg.jobs, "an integer >= 1")
        envs = None if cfg.envs is None else list(cfg.envs)
        seeds = None if cfg.seeds is None else [int(s) for s in cfg.seeds]
        if "train" in cfg.steps:
            train_references(cfg.bundle, envs=envs, algos=list(cfg.algos), seeds=seeds,
                             jobs=cfg.jobs)
        for path in write_reference_report(cfg.bundle) if "report" in cfg.steps else []:
            print(f"SB3 reference report: {path}")
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
