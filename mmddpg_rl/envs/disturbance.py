"""The MuJoCo hook: an external force on a named body, and actuator/damping mismatch.

It is a Gymnasium wrapper on purpose: it lives inside each env instance, so it keeps working
when envs run in worker processes (a TorchRL transform on the parent side could not reach the
worker's ``MjData``).
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np

from ..errors import ConfigError


def _name_id(model, kind, name: str, what: str) -> int:
    idx = mujoco.mj_name2id(model, kind, name)
    if idx < 0:
        n = {mujoco.mjtObj.mjOBJ_BODY: model.nbody, mujoco.mjtObj.mjOBJ_JOINT: model.njnt}[kind]
        names = [mujoco.mj_id2name(model, kind, i) for i in range(n)]
        raise ConfigError(f"{what}={name!r} is not in the MuJoCo model: it has {names}")
    return idx


class ForceDisturbance(gym.Wrapper):
    """Applies ``force`` (newtons, world frame, at the body's centre of mass) on every step.

    ``step(action, force)`` writes ``data.xfrc_applied[body, :d] = force`` before the physics
    step (it persists across the frame-skip sub-steps), unclipped: the training bound belongs
    to the adversary policy, and evaluation applies forces far above it. ``info`` carries
    ``disturbance_cost = ||force||^2`` of the force actually applied.
    """

    def __init__(self, env: gym.Env, body: str, force_dim: int, arm_joints: tuple[str, ...]):
        super().__init__(env)
        model = env.unwrapped.model
        self.body_id = _name_id(model, mujoco.mjtObj.mjOBJ_BODY, body, "body")
        self.force_dim = force_dim
        joint_ids = [_name_id(model, mujoco.mjtObj.mjOBJ_JOINT, j, "joint") for j in arm_joints]
        # one dof per hinge joint; dof address resolves the joint into model.dof_damping
        self.arm_dofs = np.array([model.jnt_dofadr[j] for j in joint_ids], dtype=np.int64)
        self._nominal_gear = model.actuator_gear[:, 0].copy()
        self._nominal_damping = model.dof_damping.copy()
        self._force = np.zeros(force_dim, dtype=np.float64)
        self.gear_scale = 1.0
        self.damping_scale = 1.0

    def set_mismatch(self, gear_scale: float = 1.0, damping_scale: float = 1.0) -> None:
        """Scale every actuator's gear and the arm joints' damping, from nominal values."""
        for key, value in (("gear_scale", gear_scale), ("damping_scale", damping_scale)):
            if not np.isfinite(value) or value <= 0:
                raise ConfigError(f"{key}={value!r} is not allowed: a finite number > 0")
        model = self.env.unwrapped.model
        model.actuator_gear[:, 0] = self._nominal_gear * gear_scale
        model.dof_damping[:] = self._nominal_damping
        model.dof_damping[self.arm_dofs] = self._nominal_damping[self.arm_dofs] * damping_scale
        self.gear_scale, self.damping_scale = float(gear_scale), float(damping_scale)

    def step(self, action, force=None):
        data = self.env.unwrapped.data
        if force is None:
            self._force[:] = 0.0
        else:
            self._force[:] = force
        data.xfrc_applied[self.body_id, : self.force_dim] = self._force
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["disturbance_cost"] = float(self._force @ self._force)
        return obs, reward, terminated, truncated, info


def make_gym_env(task, gear_scale: float = 1.0, damping_scale: float = 1.0) -> ForceDisturbance:
    """A Gymnasium env of ``task`` with the force hook; time limit handled by the caller.

    The checker/order wrappers of ``gym.make`` are skipped: they cost more than the physics.
    """
    base = gym.make(task.gym_id, disable_env_checker=True).unwrapped
    env = ForceDisturbance(base, task.body, task.force_dim, task.arm_joints)
    env.set_mismatch(gear_scale, damping_scale)
    return env
