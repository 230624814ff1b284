# Stable-Baselines3's DDPG and TD3 as the reference for a bundle's own DDPG and TD3 runs
# (issue 31 item 1; mmddpg_rl/sb3_reference.py): each bundled run's settings and seed number
# given to SB3, both actors played on SPEC §6's 50 reference episodes, the comparison
# written beside the bundle's runs (sb3_reference.csv / .json / .md / _<env>.png). E.g.
#   python recipes/sb3_reference.py bundle=results/rarl_tasks envs=[halfcheetah] seeds=[0,1,2]
defaults:
  - sb3_reference_schema
  - _self_

bundle: results/rarl_tasks
envs: null          # null: every env of the bundle
algos: [ddpg, td3]
seeds: null         # null: every bundled seed
steps: [train, report]
jobs: 2             # SB3 runs at once, one torch thread each

hydra:
  run:
    dir: outputs/sb3_reference/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
