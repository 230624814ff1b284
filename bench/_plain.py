"""The plain-PyTorch reference of one training step: no TorchRL, no TensorDict (called the
"floor" before issue 34, a word MMDDPG's normaliser also uses).

For each algorithm of SPEC §3 this module holds the same networks as ``mmddpg_rl.models``
(``nn.Linear`` stacks: actors ``obs -> 256 -> 256 -> act`` with tanh hidden layers and a
``loc + scale·tanh`` head, critics ``cat(inputs) -> 256 -> 256 -> 1`` with ReLU), written as
functions of flat parameter lists so that a critic can be evaluated with detached
("frozen") parameters exactly as the losses do, and the exact update of the algorithm:

- the same ops as ``mmddpg_rl/objectives/*.py`` (``_plain_losses.PLAIN``) (targets under ``no_grad``, the stop-gradients
  of each player's term), minus the diagnostics the losses also return;
- the trainer's way of stepping (``mmddpg_rl.trainer.update``): the critics' losses summed,
  one ``backward``, one step of the one fused Adam (one param group per learning rate, Table
  II); then the players' losses against the updated critics, ``backward``, the same Adam
  (groups without gradients are skipped); then one ``torch._foreach_lerp_`` of every target.

A step of the reference is: one env step of a raw Gymnasium env, one replay sample (``randint``
into a preallocated tensor of random transitions), one acting forward (user actor, plus the
adversary where there is one, with OU noise in numpy), one update. ``run_plain`` times each
phase; ``update_flops`` counts the update's FLOPs (``FlopCounterMode``) and
``matmul_ceiling`` replays every matmul the update runs, with its exact shapes and strides,
to measure this machine's rate on them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

from _plain_losses import PLAIN
from mmddpg_rl.envs import task_spec

ACTIVATIONS = {nn.Tanh: torch.tanh, nn.ReLU: torch.relu, nn.ELU: F.elu}


def algorithms() -> tuple[str, ...]:
    """Every registered algorithm that has a plain update (``_plain_losses.PLAIN``)."""
    from mmddpg_rl.algorithms import REGISTRY

    return tuple(name for name in REGISTRY if name in PLAIN)


ALGOS = algorithms()


# --------------------------------------------------------------------------- networks
class PlainNet:
    """One of the loss's networks as flat parameter lists: ``[W0, b0, W1, b1, ...]`` (a copy
    of the loss's own initial weights) and a target copy. An actor's output goes through its
    ``loc + scale·tanh`` head; a critic's inputs are concatenated."""

    def __init__(self, module, params, target):
        net = module.module
        mlp = next(m for m in net.modules() if isinstance(m, nn.Sequential) and
                   any(isinstance(c, nn.Linear) for c in m.children()))
        self.act = ACTIVATIONS[next(type(c) for c in mlp.children()
                                    if not isinstance(c, nn.Linear))]
        head = [m for m in net.modules() if hasattr(m, "loc") and hasattr(m, "scale")]
        self.loc, self.scale = (head[0].loc.clone(), head[0].scale.clone()) if head else (None,
                                                                                          None)
        self.params = [p.detach().clone().requires_grad_() for p in _weights(params)]
        self.target = [p.detach().clone() for p in _weights(target)]

    def __call__(self, *inputs, params=None):
        ps = self.params if params is None else params
        h = torch.cat(inputs, dim=-1) if len(inputs) > 1 else inputs[0]
        for i in range(0, len(ps) - 2, 2):
            h = self.act(F.linear(h, ps[i], ps[i + 1]))
        out = F.linear(h, ps[-2], ps[-1])
        return out if self.loc is None else self.loc + self.scale * torch.tanh(out)

    def frozen(self, *inputs):
        """Gradient to the inputs only, never to the parameters (``params.detach()``)."""
        return self(*inputs, params=[p.detach() for p in self.params])

    def tgt(self, *inputs):
        return self(*inputs, params=self.target)


def _weights(params) -> list[torch.Tensor]:
    return [v for k, v in params.items(True, True) if k[-1] in ("weight", "bias")]


# --------------------------------------------------------------------------- algorithms
@dataclass
class Setup:
    algo: str
    env: str
    cfg: object  # the run's config (``cfg.algo`` is what the plain losses read)
    spec: object  # the registry's Algorithm
    obs_dim: int
    act_dim: int
    act_bound: float
    adv_dim: int  # 0: no adversary actor
    adv_bound: float
    force: bool  # the adversary's action is a force on a body
    nets: dict = field(default_factory=dict)  # loss network name -> PlainNet
    optimizer: torch.optim.Optimizer = None
    live: list = field(default_factory=list)  # every trainable tensor with a target
    targets: list = field(default_factory=list)
    loss: object = None  # the loss module the networks were copied from

    @property
    def user(self) -> PlainNet:
        return self.nets["user_actor"]

    @property
    def adversary(self) -> PlainNet | None:
        return self.nets.get("adversary_actor")


def make_setup(algo: str, env: str) -> Setup:
    """The algorithm's networks as its registry entry builds them (same shapes, same initial
    weights for a seed), one fused Adam over its learning-rate groups, its plain losses."""
    from torchrl.objectives.utils import ValueEstimators

    from _timing import compose
    from mmddpg_rl.algorithms import get_algorithm
    from mmddpg_rl.envs import ADVERSARY_ACTION, USER_ACTION, make_env

    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r}: one of {ALGOS}")
    spec = get_algorithm(algo)
    cfg = compose([f"env={env}", f"algo={algo}"])
    tenv = make_env(env, seed=0, adversary_force=spec.uses_force, init_tracker=False)
    parts = spec.build(cfg, tenv)
    actions = tenv.full_action_spec
    tenv.close()
    loss = parts.loss
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.algo.gamma)
    user = actions[USER_ACTION]
    adv = actions[ADVERSARY_ACTION] if spec.uses_force else (
        user if "adversary_actor" in loss.networks else None)
    s = Setup(algo, env, cfg, spec, tenv.observation_spec["observation"].shape[-1],
              user.shape[-1], float(user.space.high.max()),
              0 if adv is None else adv.shape[-1],
              float(user.space.high.max()) if adv is None else float(adv.space.high.max()),
              spec.uses_force, loss=loss)
    for name in loss.networks:
        s.nets[name] = PlainNet(getattr(loss, name), getattr(loss, f"{name}_params"),
                                getattr(loss, f"target_{name}_params"))
    owner = {id(p): name for name in loss.networks
             for p in getattr(loss, f"{name}_params").values(True, True)}
    groups = []
    for params, lr in parts.groups.values():  # each group: the networks its leaves are of
        names = list(dict.fromkeys(owner[id(p)] for p in params))
        groups.append({"params": [p for n in names for p in s.nets[n].params], "lr": lr})
    s.optimizer = torch.optim.Adam(groups, fused=True)
    s.live = [p for n in s.nets.values() for p in n.params]
    s.targets = [p for n in s.nets.values() for p in n.target]
    return s


def critic_loss(s: Setup, b: dict) -> torch.Tensor:
    """Phase 1, the sum of the critics' losses (targets under ``no_grad``)."""
    return PLAIN[s.algo].critic_loss(s.nets, b, s.cfg.algo)


def actor_loss(s: Setup, b: dict) -> torch.Tensor:
    """Phase 2, the sum of the players' losses against the (updated) critics, frozen."""
    return PLAIN[s.algo].actor_loss(s.nets, b, s.cfg.algo)


# --------------------------------------------------------------------------- replay
class Replay:
    """Random transitions packed in one preallocated ``[N, D]`` tensor; one gather a sample."""

    def __init__(self, s: Setup, size: int, batch: int):
        fields = {"obs": s.obs_dim, "next_obs": s.obs_dim, "action": s.act_dim,
                  "cost": 1, "terminated": 1}
        if s.force:
            fields |= {"force": s.adv_dim, "disturbance_cost": 1}
        self.fields = fields
        self.splits = list(fields.values())
        self.data = torch.randn(size, sum(self.splits))
        term_col = sum(self.splits[: list(fields).index("terminated")])
        self.data[:, term_col] = 0.0  # both tasks only truncate
        self.size, self.batch = size, batch

    def sample(self) -> dict:
        idx = torch.randint(self.size, (self.batch,))
        rows = self.data.index_select(0, idx)
        out = dict(zip(self.fields, rows.split(self.splits, dim=1)))
        for k in ("cost", "terminated", "disturbance_cost"):
            if k in out:
                out[k] = out[k].squeeze(-1)
        return out


def update(s: Setup, b: dict, phases: list | None = None) -> None:
    """One gradient step as the trainer takes it (``mmddpg_rl.trainer.update``): the critics'
    losses, backward, Adam; then the players' losses against the updated critics, backward,
    Adam (groups without gradients are skipped); then a lerp of every target."""
    forward = backward = adam = 0
    for phase_loss in (critic_loss, actor_loss):
        t0 = time.perf_counter_ns()
        loss = phase_loss(s, b)
        t1 = time.perf_counter_ns()
        s.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t2 = time.perf_counter_ns()
        s.optimizer.step()
        t3 = time.perf_counter_ns()
        forward, backward, adam = forward + t1 - t0, backward + t2 - t1, adam + t3 - t2
    with torch.no_grad():
        torch._foreach_lerp_(s.targets, s.live, s.cfg.algo.tau)
    if phases is not None:
        phases.append((forward, backward, adam, time.perf_counter_ns() - t3))


# --------------------------------------------------------------------------- acting + env
class Acting:
    """A raw Gymnasium env stepped with the deterministic actors plus OU noise (numpy)."""

    def __init__(self, s: Setup, seed: int = 0):
        task = task_spec(s.env)
        self.s = s
        self.env = gym.make(task.gym_id)
        self.obs, _ = self.env.reset(seed=seed)
        self.rng = np.random.default_rng(seed)
        self.data = self.env.unwrapped.data
        import mujoco

        self.body = mujoco.mj_name2id(self.env.unwrapped.model, mujoco.mjtObj.mjOBJ_BODY,
                                      task.body)
        self.noise_u = np.zeros(s.act_dim)
        self.noise_w = np.zeros(s.adv_dim)
        self.w = np.zeros(s.adv_dim)

    def _ou(self, x, bound):
        ex = self.s.cfg.algo.exploration
        x += ex.theta * (0.0 - x) * ex.dt + ex.sigma * bound * math.sqrt(ex.dt) * (
            self.rng.standard_normal(x.shape))
        return x

    def act(self) -> np.ndarray:
        s = self.s
        with torch.no_grad():
            o = torch.from_numpy(self.obs).float()
            a = s.user(o).numpy() + self._ou(self.noise_u, s.act_bound)
            a = np.clip(a, -s.act_bound, s.act_bound)
            if s.adversary is not None:
                mu = s.adversary(o).numpy()
                if s.force:
                    w = mu + self._ou(self.noise_w, s.adv_bound)
                    self.w = np.clip(w, -s.adv_bound, s.adv_bound)
                elif PLAIN[s.algo].execute is not None:
                    a = PLAIN[s.algo].execute(s.cfg.algo, a, mu, self.rng)
        return a

    def step(self, a) -> None:
        if self.s.force:
            self.data.xfrc_applied[self.body, : self.s.adv_dim] = self.w
        self.obs, _, term, trunc, _ = self.env.step(a)
        if term or trunc:
            self.obs, _ = self.env.reset()
            self.noise_u[:] = 0.0
            self.noise_w[:] = 0.0

    def close(self):
        self.env.close()


@dataclass
class PlainResult:
    algo: str
    env: str
    step_us: list[float]  # per repeat: mean µs of one full plain step
    phase_us: dict[str, float]  # medians over repeats of each phase's mean µs

    @property
    def steps_per_s(self) -> float:
        return 1e6 / float(np.median(self.step_us))

    @property
    def update_ms(self) -> float:
        return self.phase_us["update"] / 1e3


def run_plain(algo: str, env: str, *, window: int = 500, repeats: int = 3,
              buffer: int = 100_000, batch: int = 128, warmup: int = 50,
              seed: int = 0) -> PlainResult:
    torch.manual_seed(seed)
    s = make_setup(algo, env)
    replay = Replay(s, buffer, batch)
    acting = Acting(s, seed)
    for _ in range(warmup):
        acting.step(acting.act())
        update(s, replay.sample())
    per_repeat, phases_med = [], {}
    names = ("env", "sample", "act", "loss_forward", "backward", "optimizer", "lerp")
    rows = []
    for _ in range(repeats):
        acc = np.zeros(len(names))
        ph: list = []
        t_start = time.perf_counter_ns()
        for _ in range(window):
            t0 = time.perf_counter_ns()
            a = acting.act()
            t1 = time.perf_counter_ns()
            acting.step(a)
            t2 = time.perf_counter_ns()
            b = replay.sample()
            t3 = time.perf_counter_ns()
            update(s, b, ph)
            acc[:3] += (t2 - t1, t3 - t2, t1 - t0)
        per_repeat.append((time.perf_counter_ns() - t_start) / window / 1e3)
        acc[3:] = np.asarray(ph, dtype=float).sum(axis=0)
        rows.append(acc / window / 1e3)
    acting.close()
    med = np.median(np.asarray(rows), axis=0)
    phases_med = dict(zip(names, med.tolist()))
    phases_med["update"] = float(sum(med[3:]))
    return PlainResult(algo, env, per_repeat, phases_med)


# --------------------------------------------------------------------------- FLOPs
_MATMULS = {torch.ops.aten.mm.default, torch.ops.aten.addmm.default, torch.ops.aten.bmm.default,
            torch.ops.aten.baddbmm.default}


class _RecordMatmuls(TorchDispatchMode):
    """Records every matmul op with its arguments' sizes/strides (tensors) or values."""

    def __init__(self):
        super().__init__()
        self.calls: list = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in _MATMULS:
            sig = tuple(("T", tuple(a.shape), tuple(a.stride())) if isinstance(a, torch.Tensor)
                        else a for a in args)
            self.calls.append((func, sig, tuple(sorted(kwargs.items()))))
        return func(*args, **kwargs)


def _one_update(s: Setup, replay: Replay) -> None:
    update(s, replay.sample())


def update_flops(algo: str, env: str) -> tuple[int, list]:
    """``(FLOPs of one update per FlopCounterMode, the update's matmul calls)``."""
    torch.manual_seed(0)
    s = make_setup(algo, env)
    replay = Replay(s, 10_000, 128)
    _one_update(s, replay)  # Adam state exists, as in steady state
    with FlopCounterMode(display=False) as counter:
        _one_update(s, replay)
    rec = _RecordMatmuls()
    with rec:
        _one_update(s, replay)
    return counter.get_total_flops(), rec.calls


def _mm_flops(func, sig) -> int:
    shapes = [x[1] for x in sig if isinstance(x, tuple) and x and x[0] == "T"]
    if func in (torch.ops.aten.mm.default, torch.ops.aten.addmm.default):
        (m, k), (_, n) = shapes[-2], shapes[-1]
        return 2 * m * k * n
    (bt, m, k), (_, _, n) = shapes[-2], shapes[-1]
    return 2 * bt * m * k * n


def time_matmul(func, sig, kwargs, *, min_time: float = 0.05, repeats: int = 5) -> float:
    """Best-of-``repeats`` seconds of one call of ``func`` with exactly these shapes/strides."""
    args = [torch.empty_strided(x[1], x[2]).normal_()
            if isinstance(x, tuple) and x and x[0] == "T" else x for x in sig]
    kw = dict(kwargs)
    for _ in range(20):
        func(*args, **kw)
    n = 50
    while True:
        t = time.perf_counter()
        for _ in range(n):
            func(*args, **kw)
        dt = time.perf_counter() - t
        if dt >= min_time:
            break
        n *= 2
    best = dt / n
    for _ in range(repeats - 1):
        t = time.perf_counter()
        for _ in range(n):
            func(*args, **kw)
        best = min(best, (time.perf_counter() - t) / n)
    return best


@dataclass
class Ceiling:
    flops: int  # FlopCounterMode's count of one update
    matmul_flops: int  # sum over the recorded matmuls (should equal flops)
    matmul_s: float  # measured seconds of all of the update's matmuls
    n_matmuls: int
    shapes: list  # (op, shapes, count, GFLOP/s)

    @property
    def gflop(self) -> float:
        return self.flops / 1e9

    @property
    def rate(self) -> float:  # GFLOP/s on the update's own shapes
        return self.matmul_flops / self.matmul_s / 1e9

    @property
    def updates_per_s(self) -> float:  # if only the FLOPs cost time
        return 1.0 / self.matmul_s


def matmul_ceiling(algo: str, env: str, cache: dict | None = None) -> Ceiling:
    """The update's FLOPs and the measured time of exactly its matmuls (``cache``: by shape)."""
    flops, calls = update_flops(algo, env)
    cache = {} if cache is None else cache
    counts: dict = {}
    for func, sig, kw in calls:
        counts[(func, sig, kw)] = counts.get((func, sig, kw), 0) + 1
    total_s, total_f, shapes = 0.0, 0, []
    for (func, sig, kw), n in counts.items():
        if (func, sig, kw) not in cache:
            cache[(func, sig, kw)] = time_matmul(func, sig, kw)
        dt = cache[(func, sig, kw)]
        f = _mm_flops(func, sig)
        total_s += n * dt
        total_f += n * f
        dims = [x[1] for x in sig if isinstance(x, tuple) and x and x[0] == "T"][-2:]
        shapes.append((func.__name__.split(".")[0], dims, n, f / dt / 1e9))
    return Ceiling(flops, total_f, total_s, len(calls), shapes)


# --------------------------------------------------------------------------- check
def check_against_ours(algo: str, env: str) -> tuple[float, float]:
    """Both phases' losses of the plain update and of our loss module on one batch, same
    weights (the plain networks are copies of the loss's).

    Returns the largest relative differences (critic phase, actor phase).
    """
    from tensordict import TensorDict

    from mmddpg_rl.envs import ADVERSARY_ACTION, USER_ACTION

    torch.manual_seed(0)
    s = make_setup(algo, env)
    loss = s.loss
    b = Replay(s, 1000, 128).sample()
    b["cost"] = b["cost"].abs()
    if "disturbance_cost" in b:
        b["disturbance_cost"] = b["disturbance_cost"].abs()
    term = b["terminated"].bool().unsqueeze(-1)
    nxt = {"observation": b["next_obs"], "cost": b["cost"].unsqueeze(-1),
           "reward": -b["cost"].unsqueeze(-1), "done": term, "terminated": term,
           "truncated": torch.zeros_like(term)}
    root = {"observation": b["obs"], USER_ACTION: b["action"]}
    if s.force:
        root[ADVERSARY_ACTION] = b["force"]
        nxt["disturbance_cost"] = b["disturbance_cost"].unsqueeze(-1)
    td = TensorDict({**root, "next": nxt}, batch_size=[128])

    def same_draws(phase, *args):  # a loss that samples noise draws the same numbers in both
        with torch.random.fork_rng():
            torch.manual_seed(1)
            return phase(*args)

    out = []
    for plain_phase, our_phase in ((critic_loss, loss.critic_losses),
                                   (actor_loss, loss.actor_losses)):
        mine, theirs = same_draws(plain_phase, s, b), same_draws(our_phase, td.clone())
        ref = sum(v for k, v in theirs.items() if k.startswith("loss_"))
        out.append(float(((mine - ref).abs() / ref.abs().clamp_min(1e-8)).detach()))
    return tuple(out)
