# InvertedPendulum-v5 for RARL's test (Pinto et al. 2017, "Robust Adversarial Reinforcement Learning").
# Sources: [RARL §5] the paper's text (which bodies, which force dimension); [gym-adv] the
# authors' environment code, lerrel/gym-adv gym/envs/adversarial/mujoco/inverted_pendulum.py (bound per axis);
# [v5] Gymnasium's InvertedPendulum-v5 model and time limit; [ours] our choice.
defaults:
  - /env_schema@_here_
  - _self_

name: invertedpendulum
id: InvertedPendulum-v5
label: InvertedPendulum
max_episode_steps: null  # [v5] null: Gymnasium's registered time limit (1000 steps)
bodies: [pole]          # [RARL §5] a 2-D force on the pole
force_axes: [xz]
force_bound: 5.0      # [gym-adv] N per axis
arm_joints: null     # [ours] damping mismatch on every actuated joint
terminates: true        # [v5] the pole falling past 0.2 rad ends the episode
positive_rewards: true  # [v5] +1 per step alive: cost = −reward < 0 (docs/design.md)
# [ours] zero-mean constant force per episode, per-axis std 0.5, 1 and 2 times the bound
disturbance: {kind: axis_std, axis_stds: [[0.5], [1.0], [2.0]], relative: true}

gear_scale: 1.0
damping_scale: 1.0
mass_scale: 1.0
friction_scale: 1.0
body: null
