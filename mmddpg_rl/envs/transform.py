"""The two-player channel as a TorchRL transform over TorchRL's own Gymnasium env.

:class:`TwoPlayerForce` turns TorchRL's ``GymEnv`` / ``GymWrapper`` of any Gymnasium MuJoCo
task into the project's two-player env: the base env's ``"action"`` becomes the user's
``("user","action")`` (its own group), an ``("adversary","action")`` group is added (a force
vector in newtons, one block of world axes per pushed body, bounded by ``±task.force_bound``
in the spec), the force is written into the base env's ``MjData.xfrc_applied`` before every
physics step, and every step emits ``("next","cost") = −reward`` and
``("next","disturbance_cost") = ‖w‖²`` of the force applied. The keys and specs are
the same over either base env, so the same policies run on both.

The transform reaches MuJoCo through its own base env, so it must live in the same process
as that env: inside ``SerialEnv`` / ``ParallelEnv`` build it in the worker's
``create_env_fn`` (``make_transform_env`` is such a function), never on the batched env.
Training builds it over :class:`~mmddpg_rl.envs.torchrl_env.MujocoBatchEnv` (``make_env``),
the project's lockstep batch of bare MuJoCo instances in one process, which a seed batch
needs and which steps faster than TorchRL's ``GymWrapper`` (docs/design.md, "Envs").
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

from ..errors import ConfigError, bad_value
from .disturbance import ForceWriter, ModelMismatch, make_mujoco_env
from .specs import TaskSpec
from .torchrl_env import ADVERSARY_ACTION, USER_ACTION, MujocoBatchEnv

_BASE_ACTION = "action"


class TwoPlayerForce(Transform):
    """User and adversary groups over a MuJoCo task's TorchRL env: a single-env ``GymEnv`` /
    ``GymWrapper``, or the project's :class:`MujocoBatchEnv` of N instances in lockstep
    (what ``make_env`` trains on; the force is then ``[N, force_dim]``, row i for instance
    i).

    ``adversary_force=False``: no adversary group (the force stays zero), for the algorithms
    whose adversary acts through the user's action. The mismatch scales are applied to the
    base env's models as soon as the transform reaches them (``set_mismatch`` changes them;
    a sequence gives each instance its own).
    """

    def __init__(self, task: TaskSpec, *, adversary_force: bool = True,
                 gear_scale=1.0, damping_scale=1.0, mass_scale=1.0, friction_scale=1.0):
        super().__init__(in_keys=[], out_keys=["cost", "disturbance_cost"],
                         in_keys_inv=[_BASE_ACTION], out_keys_inv=[USER_ACTION])
        self.task = task
        self.adversary_force = bool(adversary_force)
        self._scales = dict(gear_scale=gear_scale, damping_scale=damping_scale,
                            mass_scale=mass_scale, friction_scale=friction_scale)
        _instance_scales(self._scales, None)  # a bad value: one line, before any env exists
        self._sim = None  # the base env's instances, once found: _Instances
        # ||w||^2 of the forces written for the coming step, per instance; a buffer, not an
        # attribute set per step (nn.Module.__setattr__ costs more than the write itself)
        self._dist = np.zeros(1, np.float32)

    # ------------------------------------------------------------------ the MuJoCo env
    def _mujoco(self) -> "_Instances":
        """The base env's MuJoCo instances, found on first use (and the mismatch applied)."""
        sim = self._sim
        if sim is None:
            env = self.container
            if env is None:
                raise RuntimeError("TwoPlayerForce is not attached to an env")
            while isinstance(env, TransformedEnv):
                env = env.base_env
            sim = _Instances(env, self.task)
            sim.apply(_instance_scales(self._scales, len(sim.envs)))
            self._dist = np.zeros(len(sim.envs), np.float32)
            self._sim = sim
        return sim

    def set_mismatch(self, gear_scale=1.0, damping_scale=1.0, mass_scale=1.0,
                     friction_scale=1.0) -> None:
        """Scale gear, arm damping, body mass/inertia and geom friction from nominal.

        Scalars apply to every instance of the base env; sequences give one value per
        instance. Every value is checked before any instance changes, so a bad call leaves
        the env as it was.
        """
        scales = dict(gear_scale=gear_scale, damping_scale=damping_scale,
                      mass_scale=mass_scale, friction_scale=friction_scale)
        if self._sim is None and self.container is not None:
            self._mujoco()  # attached: the instance count checks the sequences' lengths
        n = len(self._sim.envs) if self._sim is not None else None
        per_instance = _instance_scales(scales, n)  # raises before anything changes
        self._scales = scales
        if self._sim is not None:
            self._sim.apply(per_instance)

    @property
    def mismatch(self) -> ModelMismatch:
        """The first instance's mismatch (the only one over a single env)."""
        return self._mujoco().mismatches[0]

    @property
    def mismatches(self) -> list[ModelMismatch]:
        return self._mujoco().mismatches

    @property
    def writer(self) -> ForceWriter:
        return self._mujoco().writers[0]

    @property
    def gym_env(self):
        """The bare Gymnasium MuJoCo env the force and the mismatch act on (the first
        instance's, over a batch)."""
        return self._mujoco().envs[0]

    @property
    def gym_envs(self) -> list:
        """Every instance's bare Gymnasium MuJoCo env, in batch order."""
        return self._mujoco().envs

    # ------------------------------------------------------------------ data
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # Runs right before the base env's step: the force written here acts during it.
        user = tensordict.get(USER_ACTION, None)
        if user is None:
            if not self.missing_tolerance:
                raise KeyError(f"{USER_ACTION!r} not found in tensordict {tensordict}")
            return tensordict
        tensordict.set(_BASE_ACTION, user)
        sim = self._mujoco()
        dist = self._dist
        if self.adversary_force:
            force = tensordict.get(ADVERSARY_ACTION, None)
            if force is None:
                raise KeyError(f"{ADVERSARY_ACTION!r} not found in tensordict {tensordict}")
            force = force.detach().cpu().numpy().reshape(len(dist), -1)
            for i, (env, writer) in enumerate(zip(sim.envs, sim.writers)):
                dist[i] = writer.write(env.data, force[i])  # float64 -> float32
        else:
            for i, (env, writer) in enumerate(zip(sim.envs, sim.writers)):
                dist[i] = writer.write(env.data, None)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
              ) -> TensorDictBase:
        reward = next_tensordict.get("reward")
        # SPEC §1: the one place where a TorchRL env's reward becomes cost.
        next_tensordict.set("cost", -reward)
        next_tensordict.set("disturbance_cost",
                            torch.from_numpy(self._dist.copy()).reshape(reward.shape))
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
        out._dist = np.zeros(1, np.float32)  # and has its own buffer
        return out

    def __getstate__(self):
        state = super().__getstate__()
        state["_sim"] = None  # MuJoCo objects stay with their process; found again there
        return state


class _Instances:
    """The MuJoCo instances under a base env, each with its own force writer and mismatch.

    The base env is TorchRL's ``GymEnv`` / ``GymWrapper`` of one Gymnasium MuJoCo env, or the
    project's :class:`~mmddpg_rl.envs.torchrl_env.MujocoBatchEnv` of several in lockstep.
    """

    def __init__(self, env: EnvBase, task: TaskSpec):
        if isinstance(env, MujocoBatchEnv):
            envs = list(env.gym_envs)
        else:
            gym_env = getattr(getattr(env, "_env", None), "unwrapped", None)
            if not hasattr(gym_env, "model") or not hasattr(gym_env, "data"):
                raise ConfigError(f"TwoPlayerForce's base env={type(env).__name__} is not "
                                  "allowed: a TorchRL GymEnv or GymWrapper of a Gymnasium "
                                  "MuJoCo task, or a MujocoBatchEnv")
            if env.batch_size != torch.Size([]):
                raise ConfigError(f"TwoPlayerForce's base env batch_size={list(env.batch_size)}"
                                  " is not allowed: one env (batch with SerialEnv/ParallelEnv,"
                                  " the transform built in each worker's create_env_fn, or"
                                  " use MujocoBatchEnv)")
            envs = [gym_env]
        self.envs = envs
        self.writers = [ForceWriter(e.model, task.forces) for e in envs]
        self.mismatches = [ModelMismatch(e.model, task.arm_joints) for e in envs]

    def apply(self, per_instance: list[dict[str, float]]) -> None:
        for mismatch, scales in zip(self.mismatches, per_instance):
            mismatch.apply(**scales)


def _instance_scales(scales: dict, n: int | None) -> list[dict[str, float]]:
    """Each of ``n`` instances' scales from scalars (every instance) or sequences of ``n``
    numbers (one per instance); every value checked, one ``ConfigError`` line naming the
    first bad one. ``n=None`` (the instances are not known yet): sequences must agree in
    length, and that length (or 1) is the count."""
    arrays = {}
    for key, value in scales.items():
        arr = _as_numbers(value)
        if arr is None or arr.ndim > 1:
            raise bad_value(key, value, "a finite number > 0 or a sequence of them")
        if not (np.isfinite(arr) & (arr > 0)).all():
            raise bad_value(key, value, "finite numbers > 0")
        arrays[key] = arr
    if n is None:
        n = next((len(a) for a in arrays.values() if a.ndim), 1)
    for key, arr in arrays.items():
        if arr.ndim and len(arr) != n:
            raise bad_value(key, scales[key], f"a number > 0 or a sequence of {n} numbers > 0"
                            " (one per instance)")
    return [{key: float(arr[i] if arr.ndim else arr) for key, arr in arrays.items()}
            for i in range(n)]


def _as_numbers(value) -> np.ndarray | None:
    """``value`` as a float64 array, or None where it is not numbers (bools included)."""
    if isinstance(value, (bool, np.bool_)):
        return None
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        return None
    if arr.dtype.kind not in "iuf":
        return None
    return arr.astype(np.float64)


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
    of ``MujocoBatchEnv`` (the same rounding as TorchRL's ``DoubleToFloat``, one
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
