# Our DDPG against SB3 DDPG at equal budgets, on SB3's own episodes (SPEC §6;
# mmddpg_rl/calibration.py). `python recipes/calibration.py` trains DDPG seeds 0-4 to the
# largest budget (a study: name=calibration), plays each run's checkpoint at every budget on
# the 50 reference episodes, and writes the table and figures to results/calibration/.
defaults:
  - calibration_schema
  - _self_

name: calibration            # the study (its runs' study tag)
envs: [reacher, pusher]
seeds: 5                     # seeds 0..4, as SB3's
budgets: [10000, 25000, 50000]  # SPEC §6's; every one a checkpoint of the run
steps: [train, evaluate, report]  # each skips what is done
jobs: 2                      # the study's parallel batches (one per env on 2 cores)
train_overrides: []          # extra recipes/train.py arguments
output_dir: results/calibration
from_csv: null               # report step only: this calibration.csv instead of the store
mlflow:
  tracking_uri: null         # null: $MLFLOW_TRACKING_URI, else the project's SQLite store
  experiment: mmddpg_rl

hydra:
  run:
    dir: outputs/calibration/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
