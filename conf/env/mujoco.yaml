# Any Gymnasium MuJoCo task by config alone, e.g.
#   recipes/train.py env=mujoco env.id=Ant-v5 env.bodies=[torso] env.force_axes=[xyz] env.force_bound=5
# Every name is checked against the MuJoCo model before training (a wrong one is one line
# that lists what the model has). The protocols use the generic grids (docs/evaluation.md).
defaults:
  - /env_schema@_here_
  - _self_

name: ${.id}             # the task is named by its id (Ant-v5)
id: ???                  # required: a Gymnasium MuJoCo id
label: null
max_episode_steps: null  # null: Gymnasium's registered time limit
bodies: ???              # required: the bodies the adversary pushes
force_axes: [xyz]        # one string per body, or one for all
force_bound: ???         # required: N per axis
arm_joints: null         # null: every actuated joint
terminates: null         # null: decided by the env (Gymnasium's terminated flag)
positive_rewards: null   # true where rewards are mostly > 0 (MMDDPG then divides by |M1|)
disturbance: null        # null: zero-mean, per-axis std 0.5, 1, 2 × force_bound
gear_scale: 1.0
damping_scale: 1.0
mass_scale: 1.0
friction_scale: 1.0
body: null
