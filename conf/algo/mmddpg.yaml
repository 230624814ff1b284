# MMDDPG: fractional minimax objective, user vs force adversary (SPEC §3). Shared settings
# (paper Table II) and their sources: mmddpg_rl/config.py (AlgoConfig); its own below.
# Sources: [A] the normaliser ablation (results/ablations/mmddpg_eps/, rule in
# docs/design.md).
defaults:
  - /mmddpg_schema@_here_
  - _self_

name: mmddpg
eps: 1.0               # [A] D = max(M, delta) + eps; the literal reading is algo.eps=1e-6
floor: 0.0             # [A] delta = floor * mean_B(stage value) / (1 - gamma); 0: max(M, 0)
# [ours] D1 = max(M1, 0) + eps (clamp, SPEC §3) or |M1| + eps (abs) for tasks whose costs are
# mostly negative; auto: abs where the task's YAML says positive_rewards (docs/design.md)
denominator: auto
