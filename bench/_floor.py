"""The eager floor of one training step: plain PyTorch, no TorchRL, no TensorDict.

For each algorithm of SPEC §3 this module holds the same networks as ``mmddpg_rl.models``
(``nn.Linear`` stacks: actors ``obs -> 256 -> 256 -> act`` with tanh hidden layers and a
``loc + scale·tanh`` head, critics ``cat(inputs) -> 256 -> 256 -> 1`` with ReLU), written as
functions of flat parameter lists so that a critic can be evaluated with detached
("frozen") parameters exactly as the losses do, and the exact update of the algorithm:

- the same ops as ``mmddpg_rl/objectives/*.py`` (targets under ``no_grad``, the stop-gradients
  of each player's term), minus the diagnostics the losses also return;
- the trainer's way of stepping (``mmddpg_rl.trainer.update``): the critics' losses summed,
  one ``backward``, one step of the one fused Adam (one param group per learning rate, Table
  II); then the players' losses against the updated critics, ``backward``, the same Adam
  (groups without gradients are skipped); then one ``torch._foreach_lerp_`` of every target.

A step of the floor is: one env step of a raw Gymnasium env, one replay sample (``randint``
into a preallocated tensor of random transitions), one acting forward (user actor, plus the
adversary where there is one, with OU noise in numpy), one update. ``run_floor`` times each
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

from mmddpg_rl.envs import task_spec

ALGOS = ("ddpg", "mmddpg", "rarl", "pr_ddpg", "nr_ddpg")
GAMMA, TAU, EPS, ALPHA = 0.99, 0.005, 1e-6, 0.1
CRITIC_LR, ACTOR_LR = 1e-3, 1e-4
HIDDEN = (256, 256)


# --------------------------------------------------------------------------- networks
def linear_stack(sizes) -> list[torch.Tensor]:
    """``[W0, b0, W1, b1, ...]`` initialised like ``nn.Linear`` (as TorchRL's MLP is)."""
    params = []
    for i, o in zip(sizes[:-1], sizes[1:]):
        layer = nn.Linear(i, o)
        params += [layer.weight.detach().clone().requires_grad_(),
                   layer.bias.detach().clone().requires_grad_()]
    return params


class Actor:
    """``loc + scale·tanh(L3 tanh(L2 tanh(L1 x)))``."""

    def __init__(self, obs_dim: int, act_dim: int, bound: float):
        self.params = linear_stack([obs_dim, *HIDDEN, act_dim])
        self.target = [p.detach().clone() for p in self.params]
        self.loc = torch.zeros(act_dim)
        self.scale = torch.full((act_dim,), float(bound))
        self.bound = float(bound)

    def __call__(self, x, params=None):
        w0, b0, w1, b1, w2, b2 = self.params if params is None else params
        h = torch.tanh(F.linear(x, w0, b0))
        h = torch.tanh(F.linear(h, w1, b1))
        return self.loc + self.scale * torch.tanh(F.linear(h, w2, b2))


class Critic:
    """``L3 relu(L2 relu(L1 cat(inputs)))``, output ``[B, 1]``."""

    def __init__(self, in_dim: int):
        self.params = linear_stack([in_dim, *HIDDEN, 1])
        self.target = [p.detach().clone() for p in self.params]

    def __call__(self, *inputs, params=None):
        w0, b0, w1, b1, w2, b2 = self.params if params is None else params
        h = torch.relu(F.linear(torch.cat(inputs, dim=-1), w0, b0))
        h = torch.relu(F.linear(h, w1, b1))
        return F.linear(h, w2, b2)

    def frozen(self, *inputs):
        """Gradient to the inputs only, never to the parameters (``params.detach()``)."""
        return self(*inputs, params=[p.detach() for p in self.params])

    def tgt(self, *inputs):
        return self(*inputs, params=self.target)


def half_mse(pred, target):
    return 0.5 * (pred - target).pow(2).mean()


# --------------------------------------------------------------------------- algorithms
@dataclass
class Setup:
    algo: str
    env: str
    obs_dim: int
    act_dim: int
    act_bound: float
    adv_dim: int  # 0: no adversary actor
    adv_bound: float
    force: bool  # the adversary's action is a force on a body (mmddpg, rarl)
    user: Actor = None
    adversary: Actor | None = None
    critics: list = field(default_factory=list)
    optimizer: torch.optim.Optimizer = None
    live: list = field(default_factory=list)  # every trainable tensor with a target
    targets: list = field(default_factory=list)


def make_setup(algo: str, env: str) -> Setup:
    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r}: one of {ALGOS}")
    task = task_spec(env)
    genv = gym.make(task.gym_id)
    obs_dim, act_dim = genv.observation_space.shape[0], genv.action_space.shape[0]
    act_bound = float(genv.action_space.high.max())
    genv.close()
    force = algo in ("mmddpg", "rarl")
    adv_dim = task.force_dim if force else (act_dim if algo in ("pr_ddpg", "nr_ddpg") else 0)
    adv_bound = task.force_bound if force else act_bound
    s = Setup(algo, env, obs_dim, act_dim, act_bound, adv_dim, adv_bound, force)
    s.user = Actor(obs_dim, act_dim, act_bound)
    if adv_dim:
        s.adversary = Actor(obs_dim, adv_dim, adv_bound)
    if algo == "ddpg" or algo in ("pr_ddpg", "nr_ddpg"):
        s.critics = [Critic(obs_dim + act_dim)]  # Q(s, a) / Q(s, executed action)
    elif algo == "mmddpg":
        s.critics = [Critic(obs_dim + act_dim + adv_dim), Critic(obs_dim + adv_dim)]
    else:  # rarl
        s.critics = [Critic(obs_dim + act_dim), Critic(obs_dim + adv_dim)]
    groups = [{"params": [p for c in s.critics for p in c.params], "lr": CRITIC_LR},
              {"params": s.user.params, "lr": ACTOR_LR}]
    nets = [*s.critics, s.user]
    if s.adversary is not None:
        groups.append({"params": s.adversary.params, "lr": ACTOR_LR})
        nets.append(s.adversary)
    s.optimizer = torch.optim.Adam(groups, fused=True)
    s.live = [p for n in nets for p in n.params]
    s.targets = [p for n in nets for p in n.target]
    return s


def critic_loss(s: Setup, b: dict) -> torch.Tensor:
    """Phase 1, the sum of the critics' losses (targets under ``no_grad``)."""
    obs, nobs, a, c, term = b["obs"], b["next_obs"], b["action"], b["cost"], b["terminated"]
    not_term = 1.0 - term
    user, adv = s.user, s.adversary
    if s.algo == "ddpg":
        (q,) = s.critics
        with torch.no_grad():
            y = c + GAMMA * not_term * q.tgt(nobs, user(nobs, user.target)).squeeze(-1)
        return half_mse(q(obs, a).squeeze(-1), y)
    if s.algo == "mmddpg":
        q1, q2 = s.critics
        w = b["force"]
        with torch.no_grad():
            pi_n, mu_n = user(nobs, user.target), adv(nobs, adv.target)
            y1 = c + GAMMA * not_term * q1.tgt(nobs, pi_n, mu_n).squeeze(-1)
            y2 = b["disturbance_cost"] + GAMMA * not_term * q2.tgt(nobs, mu_n).squeeze(-1)
        return half_mse(q1(obs, a, w).squeeze(-1), y1) + half_mse(q2(obs, w).squeeze(-1), y2)
    if s.algo == "rarl":
        q1, q2 = s.critics
        w = b["force"]
        with torch.no_grad():
            pi_n, mu_n = user(nobs, user.target), adv(nobs, adv.target)
            y1 = c + GAMMA * not_term * q1.tgt(nobs, pi_n).squeeze(-1)
            y2 = c + GAMMA * not_term * q2.tgt(nobs, mu_n).squeeze(-1)
        return half_mse(q1(obs, a).squeeze(-1), y1) + half_mse(q2(obs, w).squeeze(-1), y2)
    # pr_ddpg / nr_ddpg: one critic on the executed action
    (q,) = s.critics
    with torch.no_grad():
        pi_n, mu_n = user(nobs, user.target), adv(nobs, adv.target)
        if s.algo == "nr_ddpg":
            next_q = q.tgt(nobs, (1 - ALPHA) * pi_n + ALPHA * mu_n)
        else:
            next_q = (1 - ALPHA) * q.tgt(nobs, pi_n) + ALPHA * q.tgt(nobs, mu_n)
        y = c + GAMMA * not_term * next_q.squeeze(-1)
    return half_mse(q(obs, a).squeeze(-1), y)


def actor_loss(s: Setup, b: dict) -> torch.Tensor:
    """Phase 2, the sum of the players' losses against the (updated) critics, frozen."""
    obs = b["obs"]
    user, adv = s.user, s.adversary
    if s.algo == "ddpg":
        (q,) = s.critics
        return q.frozen(obs, user(obs)).mean()
    if s.algo == "mmddpg":
        q1, q2 = s.critics
        with torch.no_grad():  # normalisers at the buffer actions, after the critic step
            m1 = q1(obs, b["action"], b["force"]).mean()
            m2 = q2(obs, b["force"]).mean()
        d1, d2 = m1.clamp_min(0) + EPS, m2.clamp_min(0) + EPS
        pi, mu = user(obs), adv(obs)
        q1_user = q1.frozen(obs, pi, mu.detach())
        q1_adv = q1.frozen(obs, pi.detach(), mu)
        q2_adv = q2.frozen(obs, mu)
        objective = q1_adv / d1 - q2_adv / d2
        return (q1_user / d1).mean() - objective.mean()
    if s.algo == "rarl":
        q1, q2 = s.critics
        pi, mu = user(obs), adv(obs)
        return q1.frozen(obs, pi).mean() - q2.frozen(obs, mu).mean()
    (q,) = s.critics
    pi, mu = user(obs), adv(obs)
    if s.algo == "nr_ddpg":
        user_q = q.frozen(obs, (1 - ALPHA) * pi + ALPHA * mu.detach())
        adv_q = q.frozen(obs, (1 - ALPHA) * pi.detach() + ALPHA * mu)
    else:
        user_q = q.frozen(obs, pi)
        adv_q = q.frozen(obs, mu)
    return user_q.mean() - adv_q.mean()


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
        torch._foreach_lerp_(s.targets, s.live, TAU)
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
        x += 0.15 * (0.0 - x) * 0.01 + 0.2 * bound * math.sqrt(0.01) * self.rng.standard_normal(
            x.shape)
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
                elif s.algo == "nr_ddpg":
                    a = (1 - ALPHA) * a + ALPHA * mu
                elif self.rng.random() < ALPHA:  # pr_ddpg
                    a = mu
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
class FloorResult:
    algo: str
    env: str
    step_us: list[float]  # per repeat: mean µs of one full floor step
    phase_us: dict[str, float]  # medians over repeats of each phase's mean µs

    @property
    def steps_per_s(self) -> float:
        return 1e6 / float(np.median(self.step_us))

    @property
    def update_ms(self) -> float:
        return self.phase_us["update"] / 1e3


def run_floor(algo: str, env: str, *, window: int = 500, repeats: int = 3,
              buffer: int = 100_000, batch: int = 128, warmup: int = 50,
              seed: int = 0) -> FloorResult:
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
    return FloorResult(algo, env, per_repeat, phases_med)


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
_NETS = {  # floor network -> name in our loss module
    "ddpg": ("critic",), "pr_ddpg": ("critic",), "nr_ddpg": ("critic",),
    "mmddpg": ("cost_critic", "disturbance_critic"), "rarl": ("user_critic", "adversary_critic"),
}


def _weights(params) -> list[torch.Tensor]:
    return [v for k, v in params.items(True, True) if k[-1] in ("weight", "bias")]


def check_against_ours(algo: str, env: str, compose) -> tuple[float, float]:
    """Both phases' losses of the floor and of our loss module on one batch, same weights.

    Returns the largest relative differences (critic phase, actor phase).
    """
    from tensordict import TensorDict
    from torchrl.objectives.utils import ValueEstimators

    from mmddpg_rl.algorithms import get_algorithm
    from mmddpg_rl.envs import ADVERSARY_ACTION, USER_ACTION, make_env

    torch.manual_seed(0)
    cfg = compose([f"env={env}", f"algo={algo}"])
    spec = get_algorithm(algo)
    tenv = make_env(env, seed=0, adversary_force=spec.uses_force)
    loss = spec.build(cfg, tenv).loss
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.algo.gamma)
    tenv.close()
    s = make_setup(algo, env)
    pairs = [(s.user, "user_actor")] + list(zip(s.critics, _NETS[algo]))
    if s.adversary is not None:
        pairs.append((s.adversary, "adversary_actor"))
    with torch.no_grad():
        for net, name in pairs:
            for mine, theirs in ((net.params, _weights(getattr(loss, f"{name}_params"))),
                                 (net.target, _weights(getattr(loss, f"target_{name}_params")))):
                assert [m.shape for m in mine] == [t.shape for t in theirs], name
                for m, t in zip(mine, theirs):
                    m.copy_(t)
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
    out = []
    for mine, theirs in ((critic_loss(s, b), loss.critic_losses(td.clone())),
                         (actor_loss(s, b), loss.actor_losses(td.clone()))):
        ref = sum(v for k, v in theirs.items() if k.startswith("loss_"))
        out.append(float(((mine - ref).abs() / ref.abs().clamp_min(1e-8)).detach()))
    return tuple(out)
