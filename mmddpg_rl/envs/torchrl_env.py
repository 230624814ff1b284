"""TorchRL env over one or many MuJoCo instances stepped in lockstep: the base env the
two-player channel (:class:`~mmddpg_rl.envs.transform.TwoPlayerForce`) sits on in training.

One ``EnvBase`` owns ``num_envs`` bare Gymnasium MuJoCo instances and steps them in a plain
loop, so the TorchRL bookkeeping (specs, TensorDict assembly) is paid once per step for the
whole batch, not once per instance: a seed batch trains K instances this way, where
``SerialEnv`` would pay TorchRL's step K times (docs/design.md, "Envs"). It knows nothing of
forces, costs or mismatch; the transform adds them, as it does over TorchRL's ``GymEnv``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..errors import bad_value
from .disturbance import make_mujoco_env
from .specs import TaskSpec

USER_ACTION = ("user", "action")
ADVERSARY_ACTION = ("adversary", "action")


class MujocoBatchEnv(EnvBase):
    """``num_envs`` instances of the task's bare MuJoCo env, one TorchRL env.

    Keys are a plain TorchRL env's: ``"observation"`` (float32), ``"action"``, and per step
    ``("next","reward")`` and the done flags; an episode is truncated at
    ``task.max_episode_steps`` and terminated where the task's env says so.
    ``num_envs=1`` has batch size ``[]`` like any single TorchRL env.
    """

    def __init__(self, task: TaskSpec, *, num_envs: int = 1,
                 device: str | torch.device = "cpu"):
        batch_size = torch.Size([num_envs]) if num_envs > 1 else torch.Size([])
        super().__init__(batch_size=batch_size, device=device)
        self.task = task
        self.num_envs = num_envs
        #: the bare Gymnasium MuJoCo envs (``.model`` / ``.data``), one per instance
        self.gym_envs = [make_mujoco_env(task.gym_id) for _ in range(num_envs)]
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._obs = np.zeros((num_envs, self.gym_envs[0].observation_space.shape[0]), np.float32)
        self._rng_before_reset: list[dict | None] = [None] * num_envs
        self._truncate_now = False
        # the step's output shapes, read once: batch_size is a property of EnvBase
        self._scalar_shape = self.batch_size + (1,)
        self._obs_shape = self.batch_size + (self._obs.shape[1],)
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        bs = self.batch_size
        space = self.gym_envs[0].action_space
        obs_dim = self._obs.shape[1]
        self.observation_spec = Composite(
            observation=Unbounded(bs + (obs_dim,), dtype=torch.float32), shape=bs
        )
        self.action_spec = Bounded(
            torch.as_tensor(space.low, dtype=torch.float32).expand(bs + space.shape),
            torch.as_tensor(space.high, dtype=torch.float32).expand(bs + space.shape),
            bs + space.shape,
            dtype=torch.float32,
        )
        scalar = bs + (1,)
        self.reward_spec = Unbounded(scalar, dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, scalar, dtype=torch.bool),
            terminated=Categorical(2, scalar, dtype=torch.bool),
            truncated=Categorical(2, scalar, dtype=torch.bool),
            shape=bs,
        )

    # ------------------------------------------------------------------ dynamics
    def _shaped(self, array: np.ndarray, trailing: tuple[int, ...]) -> torch.Tensor:
        return torch.from_numpy(array).reshape(self.batch_size + trailing)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1).cpu().numpy()
        for i, env in enumerate(self.gym_envs):
            if mask is None or mask[i]:
                self._rng_before_reset[i] = env.np_random.bit_generator.state
                self._obs[i] = env.reset()[0]
                self._elapsed[i] = 0
        false = torch.zeros(self.batch_size + (1,), dtype=torch.bool)
        return self._on_device(
            {
                "observation": self._shaped(self._obs.copy(), (self._obs.shape[1],)),
                "done": false,
                "terminated": false.clone(),
                "truncated": false.clone(),
            }
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = self.num_envs
        action = tensordict.get("action").detach().cpu().numpy().reshape(n, -1)
        reward = np.empty(n, np.float32)
        term = np.empty(n, bool)
        for i, env in enumerate(self.gym_envs):
            obs, r, te, _, _ = env.step(action[i])
            self._obs[i] = obs
            reward[i] = r
            term[i] = te
        # in place: rebinding an attribute goes through nn.Module's __setattr__ (~10 us)
        np.add(self._elapsed, 1, out=self._elapsed)
        trunc = self._elapsed >= self.task.max_episode_steps
        if self._truncate_now:
            trunc[:] = True
            self._truncate_now = False
        scalar = self._scalar_shape
        terminated = torch.from_numpy(term).reshape(scalar)
        truncated = torch.from_numpy(trunc).reshape(scalar)
        return self._on_device(
            {
                "observation": torch.from_numpy(self._obs.copy()).reshape(self._obs_shape),
                "reward": torch.from_numpy(reward).reshape(scalar),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            }
        )

    def _on_device(self, entries: dict) -> TensorDictBase:
        # MuJoCo's numbers are born on the CPU; a GPU env hands them over in one move
        td = TensorDict(entries, batch_size=self.batch_size)
        return td if self.device.type == "cpu" else td.to(self.device)

    def _set_seed(self, seed: int | None) -> None:
        # Each instance gets its own stream; a later plain reset() continues it.
        for i, env in enumerate(self.gym_envs):
            env.reset(seed=None if seed is None else int(seed) + i)
            self._elapsed[i] = 0

    def set_instance_seeds(self, seeds: Sequence[int]) -> None:
        """Instance i draws its resets from ``seeds[i]``, as a lone env seeded so would."""
        seeds = list(seeds)
        if len(seeds) != self.num_envs or any(
            not isinstance(s, (int, np.integer)) or isinstance(s, bool) or s < 0 for s in seeds
        ):
            raise bad_value("seed", seeds, f"{self.num_envs} integers >= 0, one per instance")
        for i, (env, seed) in enumerate(zip(self.gym_envs, seeds)):
            env.reset(seed=int(seed))
            self._elapsed[i] = 0

    def truncate_at_next_step(self) -> None:
        """End every instance's episode at the next step as a time limit would (truncated:
        the losses still bootstrap). A seed batch on a task whose episodes end early asks
        for this when a checkpoint is due, so that all its episodes end on one step and the
        checkpoint restarts every instance exactly (docs/design.md)."""
        self._truncate_now = True

    # ------------------------------------------------------------------ resume
    def reset_rng_state(self) -> list[dict]:
        """Each instance's RNG state as it was just before its most recent reset.

        A checkpoint taken at an episode boundary stores this; restoring it into a new env
        (``set_reset_rng_state``) makes the new env's first reset draw the same initial state
        the interrupted run drew, so training continues exactly.
        """
        return [
            s if s is not None else env.np_random.bit_generator.state
            for s, env in zip(self._rng_before_reset, self.gym_envs)
        ]

    def set_reset_rng_state(self, states: list[dict]) -> None:
        for env, state in zip(self.gym_envs, states):
            env.np_random.bit_generator.state = state

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in self.gym_envs:
            env.close()
        super().close(raise_if_closed=raise_if_closed)
