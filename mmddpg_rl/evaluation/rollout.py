"""Running many fixed-length evaluation episodes in lockstep, and the plain reference loop.

``LockstepRunner`` plays a chunk of episodes at once on ``physics.BatchedMujoco``: every
episode is reset with its own seed, model mismatch and force, then all of them step
``max_episode_steps`` times with one batched policy forward per step. Observations and
costs (−reward, the env layer's sign) are Gymnasium's, computed for the whole batch at once.

``run_reference_episode`` is the naive one-episode-at-a-time Gymnasium loop that the tests
and the speed bench compare against.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import contextmanager

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type

from ..envs import USER_ACTION, TaskSpec, make_gym_env
from ..errors import ConfigError
from .grids import GAMMA
from .physics import BatchedMujoco, GymnasiumBatch, has_kernel  # noqa: F401  (has_kernel: public here too)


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
    """``num_envs`` episodes of ``task`` stepped in lockstep on ``BatchedMujoco``.

    Per env step: one batched policy forward (``POLICY_BLOCK``-row blocks), then every
    simulation's physics in one call of MuJoCo's native batch (a C thread pool of
    ``physics_threads`` threads, default: the CPUs this process may use; the results do
    not depend on it), then the observations and costs of all episodes in a few numpy
    operations, equal to Gymnasium's (see ``physics``).
    """

    def __init__(
        self,
        task: TaskSpec,
        num_envs: int,
        *,
        adversary_force: bool,
        physics_threads: int | None = None,
    ):
        self.task = task
        self.num_envs = num_envs
        self.adversary_force = adversary_force
        self.physics = BatchedMujoco(task, num_envs, nthread=physics_threads)
        self.obs_dim = self.physics.obs_dim

    def close(self) -> None:
        self.physics = None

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
        mass_scales: np.ndarray | float = 1.0,
        friction_scales: np.ndarray | float = 1.0,
    ) -> np.ndarray:
        """Per-step costs ``[n, max_episode_steps]`` of ``n <= num_envs`` episodes.

        Episode ``i`` is reset with Gymnasium seed ``reset_seeds[i]`` under mismatch
        ``(gear_scales[i], damping_scales[i])`` with the force ``forces[i]`` (newtons,
        float64, as planned) applied on every step. The caller holds the policy in
        ``policy_mode``.
        """
        n = len(reset_seeds)
        if not 1 <= n <= self.num_envs:
            raise ValueError(f"{n} episodes do not fit {self.num_envs} lockstep envs")
        gears = np.broadcast_to(np.asarray(gear_scales, np.float64), (n,))
        damps = np.broadcast_to(np.asarray(damping_scales, np.float64), (n,))
        model = {"mass_scales": np.broadcast_to(np.asarray(mass_scales, np.float64), (n,)),
                 "friction_scales": np.broadcast_to(np.asarray(friction_scales, np.float64),
                                                    (n,))}
        if all((v == 1.0).all() for v in model.values()):
            model = {}  # the paper's protocols: the engine's two-scale cells
        force = None
        if self.adversary_force:
            force = np.zeros((n, self.task.force_dim)) if forces is None else forces
            force = np.asarray(force, np.float64).reshape(n, self.task.force_dim)
        elif forces is not None and np.any(np.asarray(forces) != 0):
            raise ValueError("this runner has no adversary channel: forces must be None")
        device = _policy_device(policy)
        steps = self.task.max_episode_steps
        costs = np.empty((n, steps), np.float64)
        physics = self.physics
        obs = physics.reset(np.asarray(reset_seeds, np.int64), force, gears, damps, **model)
        for t in range(steps):
            action = _act(policy, torch.from_numpy(obs.astype(np.float32)), device)
            obs, costs[:, t] = physics.step(action)
        return costs


class GymnasiumRunner:
    """The plain-Gymnasium fallback for a task without a batched kernel (slower: one
    ``make_gym_env`` instance per episode slot, stepped in a Python loop,
    ``physics.GymnasiumBatch``), with the same ``run`` as ``LockstepRunner``. Episodes may
    end early (``terminated``): an ended episode's later costs are zero, so the discounted
    sum stops where the episode did; the policy then acts for the running episodes only."""

    def __init__(self, task: TaskSpec, num_envs: int, *, adversary_force: bool,
                 physics_threads: int | None = None):
        self.task = task
        self.num_envs = num_envs
        self.adversary_force = adversary_force
        self.physics = GymnasiumBatch(task, num_envs)
        self.obs_dim = self.physics.obs_dim

    def close(self) -> None:
        if self.physics is not None:
            self.physics.close()
        self.physics = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def run(self, policy, reset_seeds, forces=None, gear_scales=1.0, damping_scales=1.0,
            mass_scales=1.0, friction_scales=1.0) -> np.ndarray:
        n, d, steps = len(reset_seeds), self.task.force_dim, self.task.max_episode_steps
        if not 1 <= n <= self.num_envs:
            raise ValueError(f"{n} episodes do not fit {self.num_envs} envs")
        if not self.adversary_force and forces is not None and np.any(np.asarray(forces) != 0):
            raise ValueError("this runner has no adversary channel: forces must be None")
        scales = [np.broadcast_to(np.asarray(v, np.float64), (n,)) for v in
                  (gear_scales, damping_scales, mass_scales, friction_scales)]
        force = (np.zeros((n, d)) if forces is None or not self.adversary_force
                 else np.asarray(forces, np.float64).reshape(n, d))
        physics = self.physics
        obs = physics.reset(reset_seeds, force, *scales)
        device = _policy_device(policy)
        costs = np.zeros((n, steps), np.float64)
        action = np.zeros((n, physics.act_dim), np.float32)
        for t in range(steps):
            live = np.flatnonzero(~physics.terminated[:n])
            if not len(live):
                break
            action[live] = _act(policy, torch.from_numpy(obs[live].astype(np.float32)), device)
            obs, costs[:, t] = physics.step(action)
        return costs


def make_runner(task: TaskSpec, num_envs: int, *, adversary_force: bool,
                physics_threads: int | None = None):
    """The batched engine where the task has a kernel, else the plain-Gymnasium fallback."""
    cls = LockstepRunner if has_kernel(task) else GymnasiumRunner
    return cls(task, num_envs, adversary_force=adversary_force,
               physics_threads=physics_threads)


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
