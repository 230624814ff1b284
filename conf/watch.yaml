# Watch a policy: episodes rendered headless to a GIF or MP4 (mmddpg_rl/evaluation/video.py).
# `python recipes/watch.py run_id=<mlflow run id>`, or `checkpoint=<dir>`, or a published
# policy: `python recipes/watch.py bundle=results/paper run=reacher/mmddpg/seed0`
defaults:
  - watch_schema
  - _self_

run_id: null          # a run of the store (trained here, or imported from a bundle)
checkpoint: null      # or a checkpoint directory
bundle: null          # or a results bundle, with run naming one of its runs
run: null             # <env>/<algo>/seed<k>, as in the bundle's runs/ folder
condition: nominal    # nominal | disturbed | mismatch (SPEC §4's conditions) | attacked (docs/attack.md)
force: null           # disturbed: one constant force [N per axis]; null: the grid's last config, drawn per episode
gear_scale: 1.0       # mismatch: scales of the nominal model
damping_scale: 1.0
attack:               # attacked: a DDPG force attacker trained against the policy first (docs/attack.md)
  bound: null         # newtons per axis; null: the task's largest attack bound
  steps: 20000        # its training steps (minutes on 2 cores), the first learning_starts random
  learning_starts: 5000
episodes: 1           # the protocol's episodes 0 .. episodes-1 (same resets and forces)
seed: 0               # evaluation seed, as in recipes/evaluate.py
max_steps: null       # per episode; null: whole episodes
width: 320
height: 240
fps: null             # null: real time (1 / the env's step)
camera:
  distance: 4.5       # in units of the bodies' spread at reset
  elevation: -70.0
  azimuth: 90.0
output: null          # .gif or .mp4; null: outputs/watch/<env>-<algo>-seed<k>-<condition>.gif
log: true             # a run of the store: log the video to its artifacts (videos/)
mlflow:
  tracking_uri: null  # null: $MLFLOW_TRACKING_URI, else the project's SQLite store

hydra:
  run:
    dir: outputs/watch/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
