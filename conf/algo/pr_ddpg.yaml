# PR-DDPG (Tessler et al. 2019, PR-MDP; SPEC §3): the adversary acts in the user's action
# space and takes over the executed action with probability alpha; no external force.
# Sources: [T2] paper Table II; [S] SPEC §3; [Tessler] Tessler et al. 2019 and their code
# (tesslerc/ActionRobustRL); [ours] our choice.
defaults:
  - /pr_ddpg_schema@_here_
  - _self_

name: pr_ddpg
alpha: 0.1             # [Tessler] mixing / takeover weight
# User (and critic) gradient steps per adversary gradient step. 1 = both every step [S];
# Tessler et al.'s reference code uses 10.
user_steps_per_adversary_step: 1
gamma: 0.99            # [T2]
tau: 0.005             # [T2] all three targets, every gradient step
critic_lr: 1.0e-3      # [T2]
user_lr: 1.0e-4        # [T2]
adversary_lr: 1.0e-4   # [T2]
actor_hidden: [256, 256]   # [T2] both actors (Tessler et al. use 64x64)
critic_hidden: [256, 256]  # [T2]
actor_activation: tanh     # [T2]
critic_activation: relu    # [ours]
exploration:           # the user only; the adversary acts without noise [Tessler]
  sigma: 0.2           # [T2] in units of the user's bound ([Tessler] also 0.2)
  theta: 0.15          # [S] ([Tessler] 0.15)
  dt: 0.01             # [S] ([Tessler] 0.01)
