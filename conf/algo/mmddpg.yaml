# MMDDPG: fractional minimax objective, user vs force adversary (SPEC §3).
# Sources: [T2] paper Table II; [S] SPEC §3; [A] the normaliser ablation
# (results/ablations/mmddpg_eps/, rule in docs/design.md); [ours] our choice.
defaults:
  - /mmddpg_schema@_here_
  - _self_

name: mmddpg
eps: 1.0               # [A] D = max(M, delta) + eps; the literal reading is algo.eps=1e-6
floor: 0.0             # [A] delta = floor * mean_B(stage value) / (1 - gamma); 0: max(M, 0)
gamma: 0.99            # [T2]
tau: 0.005             # [T2] all four targets, every gradient step
critic_lr: 1.0e-3      # [T2] both critics
user_lr: 1.0e-4        # [T2]
adversary_lr: 1.0e-4   # [T2]
actor_hidden: [256, 256]   # [T2]
critic_hidden: [256, 256]  # [T2]
actor_activation: tanh     # [T2]
critic_activation: relu    # [ours]
exploration:
  sigma: 0.2           # [T2] per player, in units of its bound
  theta: 0.15          # [S]
  dt: 0.01             # [S]
