"""Our DDPG against SB3 DDPG at equal budgets (SPEC §6): `python recipes/calibration.py`
trains DDPG seeds 0-4 to 50k steps with a checkpoint at 10k, 25k and 50k (a study), plays
each on SB3's 50 reference episodes, and writes results/calibration/ (table, CSV, figures).
`steps=[report] from_csv=results/calibration/calibration.csv` rebuilds the report alone.
See mmddpg_rl/calibration.py.
"""

import subprocess
import sys
from pathlib import Path

import hydra
import pandas as pd
from omegaconf import DictConfig

from mmddpg_rl.calibration import (calibrate_study, calibration_table, check_config,
                                   train_arguments, write_calibration_report)
from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.tracking import tracking_uri

register_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="calibration")
def main(cfg: DictConfig) -> None:
    try:
        check_config(cfg)
        uri = tracking_uri(cfg.mlflow.tracking_uri)
        if "train" in cfg.steps:
            study = Path(__file__).resolve().parent / "study.py"
            done = subprocess.run([sys.executable, str(study), *train_arguments(cfg)])
            if done.returncode != 0:
                sys.exit(done.returncode)
        if "evaluate" in cfg.steps:
            res = calibrate_study(uri, cfg.mlflow.experiment, cfg.name, list(cfg.budgets))
            print(f"calibration: {len(res['played'])} checkpoints played on SB3's episodes, "
                  f"{len(res['done'])} already")
        if "report" in cfg.steps:
            table = (pd.read_csv(cfg.from_csv) if cfg.from_csv
                     else calibration_table(uri, cfg.mlflow.experiment, cfg.name))
            files = write_calibration_report(table, cfg.output_dir, cfg.name)
            print("calibration report: " + ", ".join(str(f) for f in files))
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
