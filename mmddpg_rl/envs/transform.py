"""The two-player channel as a TorchRL transform over TorchRL's own Gymnasium env.

:class:`TwoPlayerForce` turns TorchRL's ``GymEnv`` / ``GymWrapper`` of any Gymnasium MuJoCo
task into the project's two-player env: the base env's ``"action"`` becomes the user's
``("user","action")`` (its own group), an ``("adversary","action")`` group is added (a force
vector in newtons, one block of world axes per pushed body, bounded by ``±task.force_bound``
in the spec), the force is written into the base env's ``MjData.xfrc_applied`` before every
physics step, and every step emits ``("next","cost") = −reward`` and
``("next","disturbance_cost") = ‖w‖²`` of the force applied. Keys and specs are those of
``DisturbedMujocoEnv`` (``make_env``), so the same policies run on either.

The transform reaches MuJoCo through its own base env, so it must live in the same process
as that env: inside ``SerialEnv`` / ``ParallelEnv`` build it in the worker's
``create_env_fn`` (``make_transform_env`` is such a function), never on the batched env.
The force and the mismatch go through the same code as the Gymnasium wrapper
(``disturbance.ForceWriter`` / ``ModelMismatch``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import (
    Compose,
    EnvBase,
    GymWrapper,
    InitTracker,
    Transform,
    TransformedEnv,
)

from ..errors import ConfigError
from .disturbance import ForceWriter, ModelMismatch, check_scales, make_mujoco_env
from .specs import TaskSpec
from .torchrl_env import ADVERSARY_ACTION, USER_ACTION

_BASE_ACTION = "action"


class TwoPlayerForce(Transform):
    """User and adversary groups over a single-env ``GymEnv`` / ``GymWrapper`` of a MuJoCo
    task.

    ``adversary_force=False``: no adversary group (the force stays zero), for the algorithms
    whose adversary acts through the user's action. The mismatch scales are applied to the
    base env's model as soon as the transform reaches it (``set_mismatch`` changes them).
    """

    def __init__(self, task: TaskSpec, *, adversary_force: bool = True,
                 gear_scale: float = 1.0, damping_scale: float = 1.0,
                 mass_scale: float = 1.0, friction_scale: float = 1.0):
        super().__init__(in_keys=[], out_keys=["cost", "disturbance_cost"],
                         in_keys_inv=[_BASE_ACTION], out_keys_inv=[USER_ACTION])
        self.task = task
        self.adversary_force = bool(adversary_force)
        self._scales = check_scales(gear_scale=gear_scale, damping_scale=damping_scale,
                                    mass_scale=mass_scale, friction_scale=friction_scale)
        self._sim = None  # (gym env, ForceWriter, ModelMismatch) of the base env, once found
        # ||w||^2 of the force written for the coming step; a buffer, not an attribute set
        # per step (nn.Module.__setattr__ costs more than the write itself)
        self._dist = torch.zeros(1)

    # ------------------------------------------------------------------ the MuJoCo env
    def _mujoco(self):
        """The base env's MuJoCo objects, found on first use (and the mismatch applied)."""
        sim = self._sim
        if sim is None:
            env = self.container
            if env is None:
                raise RuntimeError("TwoPlayerForce is not attached to an env")
            while isinstance(env, TransformedEnv):
                env = env.base_env
            gym_env = getattr(getattr(env, "_env", None), "unwrapped", None)
            if not hasattr(gym_env, "model") or not hasattr(gym_env, "data"):
                raise ConfigError(f"TwoPlayerForce's base env={type(env).__name__} is not "
                                  "allowed: a TorchRL GymEnv or GymWrapper of a Gymnasium "
                                  "MuJoCo task")
            if env.batch_size != torch.Size([]):
                raise ConfigError(f"TwoPlayerForce's base env batch_size={list(env.batch_size)}"
                                  " is not allowed: one env (batch with SerialEnv/ParallelEnv,"
                                  " the transform built in each worker's create_env_fn)")
            writer = ForceWriter(gym_env.model, self.task.forces)
            mismatch = ModelMismatch(gym_env.model, self.task.arm_joints)
            mismatch.apply(**self._scales)
            sim = self._sim = (gym_env, writer, mismatch)
        return sim

    def set_mismatch(self, gear_scale: float = 1.0, damping_scale: float = 1.0,
                     mass_scale: float = 1.0, friction_scale: float = 1.0) -> None:
        """Scale gear, arm damping, body mass/inertia and geom friction from nominal."""
        self._scales = check_scales(gear_scale=gear_scale, damping_scale=damping_scale,
                                    mass_scale=mass_scale, friction_scale=friction_scale)
        if self._sim is not None:
            self._sim[2].apply(**self._scales)
        elif self.container is not None:
            self._mujoco()

    @property
    def mismatch(self) -> ModelMismatch:
        return self._mujoco()[2]

    @property
    def writer(self) -> ForceWriter:
        return self._mujoco()[1]

    @property
    def gym_env(self):
        """The bare Gymnasium MuJoCo env the force and the mismatch act on."""
        return self._mujoco()[0]

    # ------------------------------------------------------------------ data
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # Runs right before the base env's step: the force written here acts during it.
        user = tensordict.get(USER_ACTION, None)
        if user is None:
            if not self.missing_tolerance:
                raise KeyError(f"{USER_ACTION!r} not found in tensordict {tensordict}")
            return tensordict
        tensordict.set(_BASE_ACTION, user)
        force = None
        if self.adversary_force:
            force = tensordict.get(ADVERSARY_ACTION, None)
            if force is None:
                raise KeyError(f"{ADVERSARY_ACTION!r} not found in tensordict {tensordict}")
            force = force.detach().cpu().numpy()
        gym_env, writer, _ = self._mujoco()
        self._dist[0] = writer.write(gym_env.data, force)  # float64 -> float32, as make_env
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
              ) -> TensorDictBase:
        reward = next_tensordict.get("reward")
        # SPEC §1: the one place where reward becomes cost (as DisturbedMujocoEnv does).
        next_tensordict.set("cost", -reward)
        next_tensordict.set("disturbance_cost", self._dist.clone().reshape(reward.shape))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
               ) -> TensorDictBase:
        self._mujoco()  # the mismatch is in place before the first step
        return tensordict_reset

    # ------------------------------------------------------------------ specs
    def transform_action_spec(self, action_spec: Composite) -> Composite:
        bs = action_spec.shape
        user = action_spec[_BASE_ACTION].clone()
        groups = {"user": Composite(action=user, shape=bs, device=user.device)}
        if self.adversary_force:
            # The bound is the *training* bound the adversary policy emits; the env itself
            # applies whatever force it is given (evaluation goes far beyond it).
            b = self.task.force_bound
            groups["adversary"] = Composite(
                action=Bounded(-b, b, bs + (self.task.force_dim,), dtype=torch.float32,
                               device=user.device),
                shape=bs, device=user.device)
        return Composite(groups, shape=bs, device=action_spec.device)

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        reward = reward_spec["reward"]
        reward_spec["cost"] = reward.clone()
        reward_spec["disturbance_cost"] = Unbounded(reward.shape, dtype=reward.dtype,
                                                    device=reward.device)
        return reward_spec

    # ------------------------------------------------------------------ copies
    def clone(self):
        out = super().clone()
        out._sim = None  # a copy finds its own env
        out._dist = torch.zeros(1)  # and has its own buffer
        return out

    def __getstate__(self):
        state = super().__getstate__()
        state["_sim"] = None  # MuJoCo objects stay with their process; found again there
        return state


def find_two_player(env: EnvBase) -> TwoPlayerForce:
    """The ``TwoPlayerForce`` of a transformed env (e.g. to ``set_mismatch``)."""
    while isinstance(env, TransformedEnv):
        t = env.transform
        for sub in (t.transforms if isinstance(t, Compose) else [t]):
            if isinstance(sub, TwoPlayerForce):
                return sub
        env = env.base_env
    raise ValueError(f"no TwoPlayerForce in {type(env).__name__}")


def make_transform_env(
    task: TaskSpec,
    *,
    seed: int | None = None,
    gear_scale: float = 1.0,
    damping_scale: float = 1.0,
    mass_scale: float = 1.0,
    friction_scale: float = 1.0,
    adversary_force: bool = True,
    init_tracker: bool = True,
    device: str = "cpu",
) -> TransformedEnv:
    """The two-player env of ``task`` on TorchRL's own Gymnasium wrapper (one instance).

    The Gymnasium env under TorchRL's ``GymWrapper`` is the bare MuJoCo env with two
    wrappers only: ``DtypeObservation`` casts MuJoCo's float64 observations to the float32
    of ``DisturbedMujocoEnv`` (the same rounding as TorchRL's ``DoubleToFloat``, one
    transform fewer per step), and ``TimeLimit`` ends an episode at
    ``task.max_episode_steps`` as ``truncated`` (an unhealthy state is ``terminated``).
    ``gym.make``'s checker and order wrappers are left out, as ``make_env`` leaves them out:
    they cost more per step than the physics. ``init_tracker`` adds ``InitTracker`` as
    ``make_env`` does, so the keys are ``make_env``'s. ``seed`` seeds the first reset, as
    ``make_env(seed=...)`` does for one instance. Usable as a ``create_env_fn`` of
    ``SerialEnv`` / ``ParallelEnv`` (through ``functools.partial``).
    """
    channel = TwoPlayerForce(task, adversary_force=adversary_force, gear_scale=gear_scale,
                             damping_scale=damping_scale, mass_scale=mass_scale,
                             friction_scale=friction_scale)
    gym_env = make_mujoco_env(task.gym_id)  # a bad id: one ConfigError line, before TorchRL's
    gym_env = gym.wrappers.TimeLimit(gym.wrappers.DtypeObservation(gym_env, np.float32),
                                     task.max_episode_steps)
    base = GymWrapper(gym_env, device=device)
    transforms = [channel] + ([InitTracker()] if init_tracker else [])
    env = TransformedEnv(base, Compose(*transforms))
    try:
        channel._mujoco()  # bodies and joints checked, the mismatch applied, now
    except Exception:
        env.close()
        raise
    if seed is not None:
        env.set_seed(seed)
    return env
