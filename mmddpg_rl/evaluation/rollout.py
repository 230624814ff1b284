"""Running many fixed-length evaluation episodes in lockstep, and the plain reference loop.

``LockstepRunner`` owns one batched ``DisturbedMujocoEnv`` and plays a chunk of episodes at
once: every instance is reset with its own episode's seed, model mismatch and force, then all
of them step ``max_episode_steps`` times with one batched policy forward per step. The
per-step costs come from the env's ``("next", "cost")`` key (the env layer is the one place
where reward becomes cost).

``run_reference_episode`` is the naive one-episode-at-a-time Gymnasium loop that the tests
and the speed bench compare against.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import contextmanager

import numpy as np
import torch
from gymnasium.utils import seeding
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type

from ..envs import ADVERSARY_ACTION, USER_ACTION, DisturbedMujocoEnv, TaskSpec, make_gym_env
from ..errors import ConfigError
from .grids import GAMMA


def discounted_cost(costs, gamma: float = GAMMA) -> np.ndarray:
    """``sum_k gamma^k c_{k+1}`` over the last axis of ``costs`` (``[..., T]`` -> ``[...]``).

    Computed in float64 row by row (the same sum whatever the number of rows);
    ``costs[..., 0]`` is the cost of the first step (undiscounted).
    """
    c = np.asarray(costs, dtype=np.float64)
    return (c * float(gamma) ** np.arange(c.shape[-1], dtype=np.float64)).sum(axis=-1)


@contextmanager
def policy_mode(policy, torch_threads: int | None = None):
    """Deterministic, gradient-free, eval-mode policy for the duration of the block.

    ``torch_threads`` sets torch's intra-op threads inside the block (restored after). The
    forwards here are small, and with several threads they stall whenever another process
    holds a core (measured on 2 cores beside a training run: 28.6 s instead of 1.8 s).
    """
    was_training = getattr(policy, "training", None)
    threads_before = torch.get_num_threads()
    if was_training:
        policy.eval()
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    try:
        with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
            yield
    finally:
        if torch_threads is not None:
            torch.set_num_threads(threads_before)
        if was_training:
            policy.train(True)


def _policy_device(policy) -> torch.device:
    params = getattr(policy, "parameters", None)
    if params is not None:
        for p in params():
            return p.device
    return torch.device("cpu")


#: Rows of every policy forward. CPU GEMM kernels round differently for different batch
#: sizes (measured: row results of batches under ~20 rows differ in the last bits from
#: those of larger batches), and Pusher's contacts amplify last-bit action differences
#: into visibly different episode costs. Forwarding fixed-size blocks (the last one padded)
#: makes each episode's actions independent of how many episodes share the step.
POLICY_BLOCK = 64


def _act(policy, obs: torch.Tensor, device: torch.device) -> np.ndarray:
    """The policy's action for a batch ``[n, obs_dim]`` as ``[n, act_dim]``, batch-invariant."""
    n = obs.shape[0]
    pad = (-n) % POLICY_BLOCK
    if pad:
        obs = torch.cat([obs, obs.new_zeros(pad, obs.shape[1])])
    actions = []
    for block in obs.to(device).split(POLICY_BLOCK):
        td = TensorDict({"observation": block}, batch_size=[POLICY_BLOCK], device=device)
        out = policy(td)
        out = td if out is None else out
        action = out.get(USER_ACTION, None)
        if action is None:
            raise ConfigError(
                f"policy did not write {USER_ACTION!r}: it wrote "
                f"{sorted(map(str, out.keys(True, True)))}"
            )
        actions.append(action.detach().to("cpu", torch.float32).reshape(POLICY_BLOCK, -1))
    return torch.cat(actions)[:n].numpy()


class LockstepRunner:
    """``num_envs`` instances of ``task`` in one batched ``DisturbedMujocoEnv``, in lockstep.

    No threads: MuJoCo's bindings release the GIL only inside ``mj_step``, about half of a
    Gymnasium step here (the rest is Python), and on the shared 2-core test machine two
    stepping threads were no faster than one. To use more cores, evaluate several policies
    in separate processes.
    """

    def __init__(self, task: TaskSpec, num_envs: int, *, adversary_force: bool):
        self.task = task
        self.num_envs = num_envs
        self.adversary_force = adversary_force
        self.env = DisturbedMujocoEnv(task, num_envs=num_envs, adversary_force=adversary_force)
        self.obs_dim = self.env.observation_spec["observation"].shape[-1]

    def close(self) -> None:
        self.env.close(raise_if_closed=False)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def run(
        self,
        policy,
        reset_seeds: np.ndarray,
        forces: np.ndarray | None = None,
        gear_scales: np.ndarray | float = 1.0,
        damping_scales: np.ndarray | float = 1.0,
    ) -> np.ndarray:
        """Per-step costs ``[n, max_episode_steps]`` of ``n <= num_envs`` episodes.

        Instance ``i`` plays an episode reset with Gymnasium seed ``reset_seeds[i]`` under
        mismatch ``(gear_scales[i], damping_scales[i])`` with the force ``forces[i]`` applied
        on every step. Instances beyond ``n`` replay the chunk's first episodes as padding and
        are discarded. The caller holds the policy in ``policy_mode``.
        """
        n = len(reset_seeds)
        if not 1 <= n <= self.num_envs:
            raise ValueError(f"{n} episodes do not fit {self.num_envs} lockstep envs")
        env, bs = self.env, self.env.batch_size
        pad = np.arange(self.num_envs) % n
        seeds = np.asarray(reset_seeds, dtype=np.int64)[pad]
        gears = np.broadcast_to(np.asarray(gear_scales, np.float64), (n,))[pad]
        damps = np.broadcast_to(np.asarray(damping_scales, np.float64), (n,))[pad]
        force = None
        if self.adversary_force:
            f = np.zeros((n, self.task.force_dim)) if forces is None else np.asarray(forces)
            force = torch.as_tensor(f[pad], dtype=torch.float32).reshape(bs + (-1,))
        elif forces is not None and np.any(np.asarray(forces) != 0):
            raise ValueError("this runner has no adversary channel: forces must be None")
        device = _policy_device(policy)
        steps = self.task.max_episode_steps
        costs = np.empty((self.num_envs, steps), np.float64)

        env.set_mismatch(gears, damps)  # per instance, before the reset of this chunk
        for g, s in zip(env.gym_envs, seeds):
            # Same generator state as ``g.reset(seed=s)``; the TorchRL reset below then draws
            # the initial state from it and keeps the env's own buffers and counters right.
            g.unwrapped.np_random = seeding.np_random(int(s))[0]
        obs = env.reset().get("observation").reshape(self.num_envs, self.obs_dim)
        for t in range(steps):
            action = torch.from_numpy(_act(policy, obs, device)).reshape(bs + (-1,))
            td = TensorDict({USER_ACTION: action}, bs)
            if force is not None:
                td.set(ADVERSARY_ACTION, force)
            nxt = env.step(td).get("next")
            obs = nxt.get("observation").reshape(self.num_envs, self.obs_dim)
            costs[:, t] = nxt.get("cost").reshape(-1).numpy()
            if nxt.get("terminated").any():
                raise RuntimeError(
                    f"{self.task.gym_id} terminated an episode early; the evaluation scores "
                    "full fixed-length episodes only"
                )
        return costs[:n]


def run_reference_episode(
    policy,
    task: TaskSpec,
    reset_seed: int,
    force: Sequence[float] | np.ndarray | None = None,
    gear_scale: float = 1.0,
    damping_scale: float = 1.0,
    env=None,
    *,
    block_forward: bool = False,
    torch_threads: int | None = None,
) -> np.ndarray:
    """Per-step costs ``[max_episode_steps]`` of one episode played the plain Gymnasium way.

    A single ``make_gym_env`` instance, ``reset(seed=reset_seed)``, then one policy call per
    step on the single observation and ``env.step(action, force)``; cost = −reward. Pass
    ``env`` to reuse an instance (its mismatch is set here).

    ``block_forward=True`` computes each action the way ``LockstepRunner`` does (inside a
    ``POLICY_BLOCK``-row forward), so the two agree to float rounding of the costs and not
    only up to the last-bit action differences that chaotic contacts amplify.
    """
    env = make_gym_env(task) if env is None else env
    env.set_mismatch(gear_scale, damping_scale)
    f = np.zeros(task.force_dim) if force is None else np.asarray(force, dtype=np.float64)
    device = _policy_device(policy)
    obs, _ = env.reset(seed=int(reset_seed))
    costs = np.empty(task.max_episode_steps, np.float64)
    with policy_mode(policy, torch_threads):
        for t in range(task.max_episode_steps):
            o = torch.as_tensor(obs, dtype=torch.float32)
            if block_forward:
                action = _act(policy, o.reshape(1, -1), device)[0]
            else:
                td = TensorDict({"observation": o}, []).to(device)
                action = policy(td).get(USER_ACTION).cpu().numpy()
            obs, reward, *_ = env.step(action, f)
            costs[t] = -reward
    return costs
