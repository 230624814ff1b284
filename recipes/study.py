"""Train and evaluate the paper's whole grid; rerun to continue where it stopped.

`python recipes/study.py` (10 seeds × 5 algos × 2 envs), or a quick look:
`python recipes/study.py name=quick seeds=2 total_steps=20000 eval_episodes=50 jobs=2`.
"""

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.study import run_study

register_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="study")
def main(cfg: DictConfig) -> None:
    try:
        run_study(cfg, Path(HydraConfig.get().runtime.output_dir) / "logs")
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except RuntimeError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
