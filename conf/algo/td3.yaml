# TD3 on cost (Fujimoto et al. 2018): twin critics, the max of their targets (costs are
# minimised), target policy smoothing, delayed actor and target updates. An optional
# baseline, not in the paper. Shared settings (paper Table II, so that TD3 differs from the
# other algorithms only in its own mechanisms) and their sources: mmddpg_rl/config.py
# (AlgoConfig); Fujimoto et al. use lr 1e-3 for both actor and critic, ReLU in the actor,
# Gaussian exploration N(0, 0.1) and 25k random steps, which this project does not adopt.
# Sources: [F] Fujimoto et al. 2018, Table 3 and their code (sfujim/TD3, TD3.py defaults).
defaults:
  - /td3_schema@_here_
  - _self_

name: td3
policy_noise: 0.2      # [F] target smoothing sigma, x the action bound (policy_noise·max_action)
noise_clip: 0.5        # [F] smoothing noise clipped to +-0.5 x the action bound
policy_delay: 2        # [F] actor step and target update every 2 critic steps (policy_freq)
