# A study's results bundle (docs/bundle.md).
# `python recipes/bundle.py export study=<name> [envs=[..]] [algos=[..]]`: store -> results/<name>/
# `python recipes/bundle.py import bundle=results/<name>`: bundle -> the MLflow store (`make ui`)
# `python recipes/bundle.py attack bundle=results/<name> [envs=[..]] [algos=[..]] [seeds=[..]]
#   [attack.*=...]`: the attack protocol on bundled policies, written into the bundle
#   (docs/attack.md; `seeds` and `attack.*` come from the schema, BundleConfig)
# `python recipes/bundle.py calibrate bundle=results/<name> [envs=[..]] [algos=[..]] [seeds=[..]]`:
#   bundled policies on SPEC §6's reference episodes (export writes them itself)
# `python recipes/bundle.py scrub bundle=results/<name>`: the machine paths older exports wrote
#   into run.json removed (store URI, checkpoint directory, resume paths; nothing else changes)
defaults:
  - bundle_schema
  - _self_

action: export         # export | import | attack | calibrate | scrub (also given as the first argument)
study: null            # export: the runs' `study` tag (required); import, attack, calibrate: names results/<study>
bundle: null           # null: results/<study> under the project root
envs: null             # export / attack / calibrate only these envs; null: every env of the study
algos: null            # export / attack / calibrate only these algorithms; null: all
torch_threads: auto    # attack: the attacker's updates; auto = the cores this process may use; N
cache_dir: null        # downloaded eval/*.csv; null: the report's per-user cache
mlflow:
  tracking_uri: null   # null: $MLFLOW_TRACKING_URI, else the project's SQLite store
  experiment: null     # export: the study's experiment (null: mmddpg_rl); import: null = bundle-<study>, its own

hydra:
  run:
    dir: outputs/bundle/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
