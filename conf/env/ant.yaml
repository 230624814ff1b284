# Ant-v5 (beyond RARL's five: gym-adv has ant variants, the paper has no Ant result).
# Sources: [v5] Gymnasium's Ant-v5; [ours] our choice. The bound is provisional: no source
# gives one, and it is to be set from the attack scan (docs/evaluation.md).
defaults:
  - /env_schema@_here_
  - _self_

name: ant
id: Ant-v5
label: Ant
max_episode_steps: null  # [v5] 1000 steps
bodies: [torso]          # [ours] as gym-adv's ant torso variant
force_axes: [xyz]
force_bound: 5.0         # [ours] provisional, as RARL's other tasks; not yet measured
arm_joints: null
terminates: true         # [v5] an unhealthy torso height ends the episode
positive_rewards: true  # [v5] alive bonus and forward speed: cost = −reward < 0 (docs/design.md)
disturbance: {kind: axis_std, axis_stds: [[0.5], [1.0], [2.0]], relative: true}
gear_scale: 1.0
damping_scale: 1.0
mass_scale: 1.0
friction_scale: 1.0
body: null
