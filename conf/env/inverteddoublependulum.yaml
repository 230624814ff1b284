# InvertedDoublePendulum-v5: a task added after the any-task refactor, by this file alone
# (RARL's paper does not use it). Sources: [v5] Gymnasium's model (bodies cart, pole,
# pole2) and time limit; [ours] our choice. The bound is provisional: no source gives one,
# and the attack scan is to set it.
defaults:
  - /env_schema@_here_
  - _self_

name: inverteddoublependulum
id: InvertedDoublePendulum-v5
label: InvertedDoublePendulum
max_episode_steps: null  # [v5] 1000 steps
bodies: [pole2]          # [ours] the upper pole, as RARL pushes the pendulum's pole
force_axes: [xz]         # [ours] the plane the poles swing in
force_bound: 1.0         # [ours] provisional, not yet measured
arm_joints: null         # every actuated joint (the cart's slider)
terminates: true         # [v5] the tip falling below y = 1 ends the episode
positive_rewards: true   # [v5] alive bonus 10 per step: cost = −reward < 0
disturbance: {kind: axis_std, axis_stds: [[0.5], [1.0], [2.0]], relative: true}
gear_scale: 1.0
damping_scale: 1.0
mass_scale: 1.0
friction_scale: 1.0
body: null
