# Robustness evaluation of one trained run (SPEC §4).
# `python recipes/evaluate.py run_id=<mlflow run id>` or `checkpoint=<path>`.
defaults:
  - evaluate_schema
  - _self_

run_id: null          # an MLflow run trained by recipes/train.py
checkpoint: null      # or a checkpoint directory
protocols: [disturbance, mismatch]
episodes: null        # per configuration; null = the paper's 500 / 100
seed: 0               # evaluation seed (forces, resets); same seed → same numbers
num_envs: null        # episodes in lockstep; null = library default
progress: true
output_dir: null      # null: Hydra's job directory
mlflow:
  tracking_uri: null  # null: $MLFLOW_TRACKING_URI, else the project's SQLite store

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
