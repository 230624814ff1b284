# PR-DDPG (Tessler et al. 2019, PR-MDP; SPEC §3): the adversary acts in the user's action
# space and takes over the executed action with probability alpha; no external force.
# Shared settings (paper Table II) and their sources: mmddpg_rl/config.py (AlgoConfig); the
# adversary has the user's network size (Tessler et al. use 64x64) and no exploration noise.
# Sources: [S] SPEC §3; [Tessler] Tessler et al. 2019 and their code
# (tesslerc/ActionRobustRL). nr_ddpg.yaml takes these values.
defaults:
  - /pr_ddpg_schema@_here_
  - _self_

name: pr_ddpg
alpha: 0.1             # [Tessler] mixing / takeover weight
# User (and critic) gradient steps per adversary gradient step. 1 = both every step [S];
# Tessler et al.'s reference code uses 10.
user_steps_per_adversary_step: 1
