# The study report from the MLflow store alone (SPEC §4–§5).
# `python recipes/report.py study=<name>`; study=null reports every evaluated run.
# `python recipes/report.py bundle=results/<name>` reads a results bundle instead of the store.
defaults:
  - report_schema
  - _self_

study: null            # the training runs' `study` tag; null: every finished, evaluated run
output_dir: null       # null: Hydra's job directory
bootstrap_reps: 2000   # stratified bootstrap replicates of the IQM / P(improvement) CIs
bootstrap_seed: 0      # same seed → same CIs
confidence: 0.95
curve_points: 100      # bins of the learning curves' common step grid
cache_dir: null        # downloaded eval/*.csv; null: a per-store folder in this user's cache dir
bundle: null           # a results bundle to read instead of the store (study=null: all of it);
                       # output_dir then defaults to the bundle, and nothing is logged to MLflow
log_to_mlflow: true    # log the files under report/ of the run tagged study_report=<name>
mlflow:
  tracking_uri: null   # null: $MLFLOW_TRACKING_URI, else the project's SQLite store
  experiment: mmddpg_rl

hydra:
  run:
    dir: outputs/report/${study_label:${study}}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
