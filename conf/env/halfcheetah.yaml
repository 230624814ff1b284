# HalfCheetah-v5 for RARL's test (Pinto et al. 2017, "Robust Adversarial Reinforcement Learning").
# Sources: [RARL §5] the paper's text (which bodies, which force dimension); [gym-adv] the
# authors' environment code, lerrel/gym-adv gym/envs/adversarial/mujoco/half_cheetah.py (bound per axis);
# [v5] Gymnasium's HalfCheetah-v5 model and time limit; [ours] our choice.
defaults:
  - /env_schema@_here_
  - _self_

name: halfcheetah
id: HalfCheetah-v5
label: HalfCheetah
max_episode_steps: null  # [v5] null: Gymnasium's registered time limit (1000 steps)
bodies: [torso, bfoot, ffoot]  # [RARL §5] 2-D forces on the torso and both feet (6-D)
force_axes: [xz]
force_bound: 5.0      # [gym-adv] N per axis
arm_joints: null     # [ours] damping mismatch on every actuated joint
terminates: false
positive_rewards: true  # [v5] forward speed once it moves: cost = −reward < 0 (docs/design.md)
# [ours] zero-mean constant force per episode, per-axis std 0.5, 1 and 2 times the bound
disturbance: {kind: axis_std, axis_stds: [[0.5], [1.0], [2.0]], relative: true}

gear_scale: 1.0
damping_scale: 1.0
mass_scale: 1.0
friction_scale: 1.0
body: null
