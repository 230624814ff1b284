"""The one training loop shared by every algorithm and every run set.

make env → build the algorithm's parts (registry) → replay buffer, optimiser, soft updates →
collector → for each env step: store, update, log, checkpoint. What differs between
algorithms lives in their loss and in :mod:`mmddpg_rl.algorithms`; what differs between a
lone run and seeds trained together in :mod:`mmddpg_rl.run_set`; which config a resumed run
takes in :mod:`mmddpg_rl.resume`; each seed's MLflow run and its checkpoints in
:mod:`mmddpg_rl.tracked_run`; never here.
"""

from __future__ import annotations

import copy
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import torch
from omegaconf import DictConfig
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector

from .algorithms import Parts, get_algorithm
from .checkpoint import non_finite
from .validation import validate
from .errors import Terminated, TrainingDiverged
from .interrupts import shielded, stop_now
from .progress import Progress
from .resume import RESUME_OVERRIDABLE  # noqa: F401  (what a resume may change; documented here)
from .run_set import LoneRun, SeedBatch, buffer_keys, run_set
from .runtime import (apply_torch_threads, apply_torch_threads_noted, matmul_precision,
                      resolve_device, set_rng_state, use_device)
from .tracked_run import Member, announce, ended, finish, open_run, write_checkpoint
from .update import learning, make_optimizer, update, user_grad_norm  # noqa: F401 (re-exported)
import json
from .run_evaluation import evaluate_tracked_run


@dataclass
class Counters:
    step: int = 0  # env steps taken
    updates: int = 0  # gradient steps taken
    episodes: int = 0


class LoopHook:
    """Explicit instrumentation of the training loop (benches, profilers): ``step(n)`` after
    each env step (``n`` env steps taken), ``update(run)`` around each gradient step (it
    must return ``run()``). This default does nothing; ``train(cfg, hook=...)`` takes one.
    Without a hook the loop calls neither."""

    def step(self, step: int) -> None:
        pass

    def update(self, run: Callable[[], TensorDict]) -> TensorDict:
        return run()


def train(cfg: DictConfig, explicit: Iterable[str] = (), *, hook: LoopHook | None = None,
          share: tuple[int, int] | None = None) -> str:
    """Train one (env, algo, seed) run, or the seeds ``cfg.seeds`` together; returns the
    MLflow run id (seeds together: their ids, comma-separated).

    With ``cfg.resume`` the run continues from that checkpoint with the checkpoint's own
    config; ``explicit`` names the keys the user set for this attempt (the recipe passes
    Hydra's command-line overrides), of which only ``RESUME_OVERRIDABLE`` may differ
    (:mod:`mmddpg_rl.resume`). What a lone run and a batch of seeds do differently is in
    :mod:`mmddpg_rl.run_set`; both go through :func:`_train`.

    ``share``: ``(cores, jobs)``, what ``torch_threads=auto`` divides (``recipes/train.py``
    passes a Hydra multirun's, :func:`mmddpg_rl.runtime.sweep_share`); None: this process's
    cores, one job.
    """
    return ",".join(_train(run_set(cfg, explicit), hook, share))


def train_seeds(cfg: DictConfig, explicit: Iterable[str] = (), *,
                hook: LoopHook | None = None, share: tuple[int, int] | None = None
                ) -> list[str]:
    """Train the seeds ``cfg.seeds`` of one (env, algo) together (:class:`SeedBatch`); one
    MLflow run per seed, whose ids are returned."""
    return _train(SeedBatch(cfg, explicit), hook, share)


def _train(runs: LoneRun | SeedBatch, hook: LoopHook | None = None,
           share: tuple[int, int] | None = None) -> list[str]:
    """Build, restore, open the MLflow runs, drive the loop: one path for every run set."""
    cfg = runs.cfg
    validate(cfg)
    stop = _StopRequest()
    stop.install()  # from here on SIGTERM stops the run(s), setup included: none stays RUNNING
    try:
        device = _runtime(cfg, share)
        algo = get_algorithm(cfg.algo.name)
        env, parts = runs.build(algo, device)
        loss, optimizer, updater = learning(parts, cfg.algo)
        buffer = runs.make_buffer(device)
        stored, first = runs.restore(loss, optimizer, buffer, env)
        counters = Counters(**stored) if stored else Counters()
        members: list[Member] = []
        try:
            for i, one in enumerate(runs.member_cfgs):
                with shielded():  # a stop raised here finds the new run among ``members``
                    members.append(open_run(one, runs.resumed[i][1] if runs.resumed else None,
                                             tags=runs.tags))
            stop.roots = [m.ckpt_root for m in members]
            announce(cfg, members)
            learner = Learner(runs, runs.learning_parts(parts), optimizer, updater, buffer,
                              buffer_keys(env), device=device, precision=cfg.matmul_precision)
        except BaseException as exc:
            finish(members, ended(exc))
            env.close(raise_if_closed=False)
            raise

        def checkpoint(final: bool = False) -> list[Path]:
            return [write_checkpoint(m, counters.step, state,
                                      {"counters": vars(counters), **meta}, rows, final)
                    for m, (state, meta, rows) in zip(
                        members, runs.checkpoints(loss, optimizer, env, buffer, device))]

        _drive(_Session(cfg, learner, members, counters, checkpoint, stop, hook), env, first,
               member_actor=lambda i: runs.member_actor(algo, loss, i))
    except Terminated as exc:
        stop.outcome = str(exc)  # said before a handed-on signal's handler exits
        raise
    finally:
        stop.uninstall()
    return [m.tracker.run_id for m in members]


def _runtime(cfg, share: tuple[int, int] | None = None) -> torch.device:
    """Apply the run's torch threads (``auto``: its share of the cores) and device (made
    current); return the device."""
    cores, jobs = share or (None, 1)
    if resolve_device(cfg.device).type == "cpu":
        apply_torch_threads_noted(cfg.torch_threads, jobs, cores)
    else:  # the GPU does the arithmetic: busy CPU cores are no note's business
        apply_torch_threads(cfg.torch_threads, jobs, cores)
    return use_device(resolve_device(cfg.device))


class Learner:
    """The replay buffer and the update of a run set: one run, or K seeds stacked. How rows
    are stored and minibatches drawn is the run set's (``runs.store``, ``runs.sample``)."""

    def __init__(self, runs: LoneRun | SeedBatch, parts: Parts, optimizer, updater, buffer,
                 keys, *, device: torch.device, precision: str = "highest"):
        self.runs, self.parts, self.optimizer, self.updater = runs, parts, optimizer, updater
        self.buffer, self.keys, self.device, self.precision = buffer, keys, device, precision
        self.seeds = runs.size

    def store(self, step: TensorDictBase) -> None:
        """``step``: one env step of every seed, batch ``[K]``."""
        self.runs.store(self.buffer, step.select(*self.keys))

    def update(self, index: int) -> TensorDict:
        batch = self.runs.sample(self.buffer)
        # the update's matmuls only: acting is one row per seed, which bfloat16 slows down
        with matmul_precision(self.precision):
            return update(self.parts, self.optimizer, self.updater, batch, index,
                          seeds=self.seeds)


def _drive(s: "_Session", env, resume_state, member_actor) -> None:
    """Collect and update until ``total_steps``, then the final checkpoint, the evaluation
    at the end (if asked) and the runs' end; every way out ends every member's run."""
    cfg, learner, members, counters = s.cfg, s.learner, s.members, s.counters
    seeds = ",".join(str(m.cfg.seed) for m in members)
    progress = Progress(cfg.total_steps, counters.step, cfg.progress,
                        desc=f"{cfg.env.name}/{cfg.algo.name}/s{seeds}")
    guard = FiniteGuard(learner, members, cfg)
    checkpoint = s.checkpoint

    def finite_checkpoint(final: bool = False) -> list[Path]:
        guard.check_parameters(counters)  # a non-finite network never reaches a checkpoint
        return checkpoint(final)

    try:
        _collect(replace(s, checkpoint=finite_checkpoint), env, resume_state, progress, guard)
        s.stop.in_loop = False
        finals = finite_checkpoint(final=True)
        if cfg.evaluate_at_end:
            _evaluate_members(s, finals, member_actor)
        finish(members, "FINISHED")
    except KeyboardInterrupt:
        finish(members, "KILLED")
        raise
    except TrainingDiverged as err:
        for i, m in enumerate(members):  # the other seeds stopped at their last checkpoint
            m.tracker.set_tags({"failure": str(err)} if i in err.seeds else {})
            m.tracker.finish("FAILED" if i in err.seeds else "KILLED")
        raise
    except Exception as err:
        for m in members:  # the FAILED run says why (a full disk, a store error, ...)
            m.tracker.note_failure(err)
        finish(members, "FAILED")
        raise
    finally:
        progress.close()
        env.close(raise_if_closed=False)


def _collect(s: "_Session", env, resume_state, progress, guard: "FiniteGuard") -> None:
    """The loop over a collector of the steps left (none for a run resumed at its end)."""
    cfg, counters, device = s.cfg, s.counters, s.learner.device
    remaining = cfg.total_steps - counters.step
    k = len(s.members)
    # a GPU run: policy and replay on the GPU, the env's TensorDicts moved there by the env
    placement = {} if device.type == "cpu" else dict(device=device, storing_device=device)
    if remaining > 0:
        collector = Collector(
            env, s.learner.parts.policy, frames_per_batch=k, total_frames=remaining * k,
            init_random_frames=max(0, cfg.learning_starts - counters.step) * k,
            # each step is read and copied into the replay buffer before the next one:
            # no trajectory ids, no fresh output TensorDict per step (~15 % of collection)
            track_traj_ids=False, return_same_td=True,
            **placement,
        )
        if resume_state is not None:
            set_rng_state(resume_state, device)
        _loop(s, collector, progress, guard)
        collector.shutdown()
    if device.type == "cuda":
        # the collector runs the loop on a side stream: the last update's kernels must
        # be done before the final checkpoint reads the parameters
        torch.cuda.synchronize(device)


def _evaluate_members(s: "_Session", finals: list[Path], member_actor) -> None:
    """Each member's user actor evaluated from its final checkpoint (``finals``) into its
    run."""
    device = s.learner.device
    for i, (m, final) in enumerate(zip(s.members, finals)):
        actor = member_actor(i)
        if actor is None:
            actor = s.learner.parts.user_actor
        if device.type != "cpu":  # evaluate on the CPU, as a re-evaluation from the
            actor = copy.deepcopy(actor).to("cpu")  # checkpoint does: same numbers
        _evaluate_at_end(m.cfg, actor, final, m.tracker)


#: Slurm's advance warning (``sbatch --signal=USR2@<seconds>``), submitit's preemption signal.
PREEMPT_SIGNAL = getattr(signal, "SIGUSR2", None)


class _StopRequest:
    """SIGTERM, SIGUSR2 or a first SIGINT (Ctrl-C) during training: finish the episode,
    checkpoint, stop (KILLED). Outside the loop (setup, final checkpoint, evaluation), or a
    second Ctrl-C, stops at once.

    SIGUSR2 is how Slurm warns a job before preemption or its time limit, and the submitit
    launcher's own handler for it requeues the job and exits at once, with no checkpoint of
    ours. So the trainer takes SIGUSR2 first; once the runs are checkpointed and ended it
    hands the signal to the Python handler it replaced (submitit's: the requeue), whose exit
    wins. A SIGUSR2 that was ignored stays ignored."""

    def __init__(self):
        self.signum: int | None = None  # the loop stops at the next episode boundary
        self.received: int | None = None
        self.outcome = "stopped"
        self.in_loop = False
        self.roots: list[Path] = []  # the runs' checkpoint roots, once they are open
        self._before = None

    def _handle(self, signum, frame):
        self.received = self.received or signum
        if self.in_loop and self.signum is None:
            self.signum = signum  # a first Ctrl-C too: the work since the checkpoint is kept
        elif signum == signal.SIGINT and self.signum is not None:  # Ctrl-C again: at once
            # resumable from the last checkpoints, where every run has one already
            roots = self.roots if all(any(r.glob("step_*")) for r in self.roots) else []
            stop_now(terminated(signum, "stopped at once by a second SIGINT, before the "
                                "checkpoint", resume=roots))
        else:
            stop_now(terminated(signum, f"stopped by signal {signal.Signals(signum).name}"))

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():
            self._before = {s: signal.signal(s, self._handle)
                            for s in (signal.SIGTERM, signal.SIGINT)}
            if PREEMPT_SIGNAL is not None and \
                    signal.getsignal(PREEMPT_SIGNAL) is not signal.SIG_IGN:
                self._before[PREEMPT_SIGNAL] = signal.signal(PREEMPT_SIGNAL, self._handle)

    def uninstall(self) -> None:
        before = self._before or {}
        for s, handler in before.items():
            signal.signal(s, handler)
        self._before = None
        owner = before.get(PREEMPT_SIGNAL)
        if self.received == PREEMPT_SIGNAL and callable(owner):
            print(f"{self.outcome}; {signal.Signals(PREEMPT_SIGNAL).name} handed on to the "
                  f"handler it interrupted", file=sys.stderr, flush=True)
            signal.raise_signal(PREEMPT_SIGNAL)


def terminated(signum: int, message: str, resume: list[Path] | None = None) -> Terminated:
    """``resume``: what to resume from (checkpoints, or checkpoint roots), named in the
    message and kept on the exception for the recipe's resume command."""
    if resume:
        arg = str(resume[0]) if len(resume) == 1 else f"'[{','.join(map(str, resume))}]'"
        exc = Terminated(f"{message}; resume with resume={arg}")
    else:
        exc = Terminated(message)
    exc.exit_code = 128 + signum
    exc.stopped, exc.resume = message, list(resume or [])
    return exc


class FiniteGuard:
    """Stops a run whose losses or networks stop being finite, cheaply: the losses are
    checked once per logging interval on the stacked per-update entries the interval means
    are computed from (and before each checkpoint), the parameters once before each
    checkpoint; nothing is added to the update itself. ``user_grad_norm`` is NaN by design
    on updates without a user step and is not checked."""

    def __init__(self, learner: Learner, members: list[Member], cfg):
        self.learner, self.members = learner, members
        self.learning_starts = int(cfg.learning_starts)
        self.updates_per_step = int(cfg.updates_per_step)

    def _seeds(self, bad: torch.Tensor) -> list[int]:
        """The seeds ``bad`` (a bool tensor whose leading dim is the seed one, when seeds
        are trained together) marks."""
        k = len(self.members)
        if k == 1 or bad.dim() == 0 or bad.shape[0] != k:
            return list(range(k))
        return [i for i, b in enumerate(bad.reshape(k, -1).any(1).tolist()) if b]

    def _who(self, seeds: list[int]) -> str:
        if len(self.members) == 1:
            return ""
        return f"seed {', '.join(str(self.members[i].cfg.seed) for i in seeds)}: "

    def _stop(self, what: str, seeds: list[int]) -> None:
        raise TrainingDiverged(
            f"{self._who(seeds)}{what}; training stopped, the last finite checkpoint "
            f"(if any) is kept in {self.members[seeds[0]].ckpt_root}", seeds)

    def check_losses(self, stacked: TensorDictBase, first_update: int) -> None:
        """``stacked``: the interval's update entries, ``[updates]`` (``[updates, K]``)."""
        for key in stacked.keys():
            if not key.startswith("loss_"):
                continue
            v = stacked.get(key)
            ok = torch.isfinite(v)
            if bool(ok.all()):
                continue
            bad = ~ok.reshape(ok.shape[0], -1)  # [updates, K] (K = 1 alone)
            update = first_update + int(bad.any(-1).nonzero()[0, 0])
            step = self.learning_starts + 1 + update // self.updates_per_step
            seeds = self._seeds(bad.T)
            self._stop(f"{key} is not finite at update {update} (env step {step})", seeds)

    def check_parameters(self, counters: Counters) -> None:
        state = self.learner.parts.loss.state_dict()
        bad = non_finite(state)
        if bad:
            seeds = self._seeds(~torch.isfinite(state[bad[0]]))
            self._stop(f"network parameter {bad[0]} is not finite at env step "
                       f"{counters.step}", seeds)


#: Update entries logged per interval as max and median besides the mean: a rare spike is
#: what matters in them, and a mean hides it.
SPIKE_KEYS = ("user_grad_norm",)


def interval_means(logs: list[TensorDict] | TensorDictBase) -> dict[str, torch.Tensor]:
    """Per logging interval: every update entry's mean, and max / median of the spiky ones
    (NaN entries, updates without that step, ignored). ``logs``: the updates' entries, or
    them stacked."""
    stacked = (logs if isinstance(logs, TensorDictBase) else torch.stack(logs)).float()
    out = dict(stacked.mean(dim=0).items())
    for key in SPIKE_KEYS:
        if key not in stacked.keys():
            continue
        v = stacked.get(key)
        seen = ~v.isnan()
        out[key] = v.nanmean(dim=0)
        out[f"{key}_median"] = v.nanmedian(dim=0).values
        out[f"{key}_max"] = torch.where(seen.any(0), v.nan_to_num(nan=-torch.inf).amax(0),
                                        torch.nan)
    return out


def _evaluate_at_end(cfg, user_actor, final: Path, tracker) -> None:
    tracker.flush()
    meta = json.loads((final / "meta.json").read_text())
    evaluate_tracked_run(user_actor, meta, uri=tracker.uri, out_dir=final / "eval",
                         episodes=cfg.eval_episodes, seed=0, progress=progress_bar(cfg))


def progress_bar(cfg) -> bool:
    return cfg.progress == "bar" or (cfg.progress == "auto" and sys.stderr.isatty())


@dataclass
class _Session:
    """What one training loop drives: the run set's learner and members (one per seed),
    their counters, how they checkpoint, the stop request, the optional hook."""

    cfg: DictConfig
    learner: Learner
    members: list[Member]
    counters: Counters
    checkpoint: Callable[..., list[Path]]
    stop: "_StopRequest"
    hook: LoopHook | None = None


@dataclass(frozen=True)
class _Every:
    """The loop's schedule as plain ints: reading a DictConfig costs ~35 µs, four times per
    step."""

    learning_starts: int
    updates_per_step: int
    log_every: int
    checkpoint_every: int
    total_steps: int

    @classmethod
    def of(cls, cfg) -> "_Every":
        return cls(int(cfg.learning_starts), int(cfg.updates_per_step), int(cfg.log_every),
                   int(cfg.checkpoint_every), int(cfg.total_steps))


class _Interval:
    """One logging interval's update entries (checked finite when read) and its rate."""

    def __init__(self, s: _Session, guard: FiniteGuard):
        self.s, self.guard = s, guard
        self.logs: list[TensorDict] = []
        self.first_update = s.counters.updates  # the update logs[0] is of
        self.t_last, self.step_last = time.perf_counter(), s.counters.step

    def checked(self) -> TensorDictBase:  # the interval's entries, stacked, losses finite
        stacked = torch.stack(self.logs)
        self.guard.check_losses(stacked, self.first_update)
        return stacked

    def update(self, n: int) -> None:
        """``n`` gradient steps, their entries kept for the interval's means."""
        s, counters = self.s, self.s.counters
        for _ in range(n):
            if s.hook is None:
                self.logs.append(s.learner.update(counters.updates))
            else:
                self.logs.append(s.hook.update(partial(s.learner.update, counters.updates)))
            counters.updates += 1

    def log(self, progress) -> None:
        """The interval's rate and update means to every member's run, and the progress."""
        s, counters, k = self.s, self.s.counters, len(self.s.members)
        now = time.perf_counter()
        rate = (counters.step - self.step_last) / (now - self.t_last)
        means = {}
        if self.logs:
            means = {key: v.reshape(-1).expand(k).tolist()
                     for key, v in interval_means(self.checked()).items()}
            self.logs, self.first_update = [], counters.updates
        for i, m in enumerate(s.members):
            metrics = {"train/steps_per_second": rate, "train/episodes": counters.episodes,
                       "train/updates": counters.updates,
                       **{f"train/{key}": v[i] for key, v in means.items()}}
            m.tracker.log_metrics(metrics, counters.step)
            m.tracker.flush()
        recent = [sum(m.stats.recent) / max(len(m.stats.recent), 1) for m in s.members]
        info = {"steps/s": rate, "ep_disc_cost": sum(recent) / k}
        if k > 1:
            info["seed_steps/s"] = rate * k
        progress.report(counters.step, info)
        self.t_last, self.step_last = now, counters.step


def _record(s: _Session, step: TensorDictBase, learning_starts: int) -> list[bool]:
    """Store the step (``[K]``) and add it to each member's episode stats; its dones."""
    k, counters = len(s.members), s.counters
    s.learner.store(step)
    counters.step += 1
    nxt = step.get("next")
    costs = nxt.get("cost").reshape(k).tolist()
    forces = nxt.get("disturbance_cost").reshape(k).tolist()
    dones = nxt.get("done").reshape(k).tolist()
    gaps = [0.0] * k
    # how far the executed action is from the user's own (the algorithm says; 0 without).
    # Warm-up steps execute a random action, and the collector's reused output still holds
    # a stale policy action then: no perturbation to measure before the policy acts
    action_gap = s.learner.parts.action_gap
    if action_gap is not None and counters.step > learning_starts:
        gaps = action_gap(step).reshape(k, -1).mean(-1).tolist()
    for m, cost, force, gap in zip(s.members, costs, forces, gaps):
        m.stats.add(cost, force, gap)
    return dones


def _aligner(collector, k: int):
    """A seed batch's episodes end together only on tasks that never terminate; elsewhere a
    due checkpoint truncates all of them at the next step (``envs.MujocoBatchEnv``):
    the env's ``truncate_at_next_step``, or None where nothing needs aligning."""
    base_env = getattr(collector.env, "base_env", collector.env)
    if k > 1 and getattr(getattr(base_env, "task", None), "terminates", False):
        return getattr(base_env, "truncate_at_next_step", None)
    return None


def _loop(s: _Session, collector, progress, guard: FiniteGuard) -> None:
    k, counters, stop = len(s.members), s.counters, s.stop
    every = _Every.of(s.cfg)
    interval = _Interval(s, guard)
    align, align_asked, pending_checkpoint = _aligner(collector, k), False, False
    stop.in_loop = True
    for data in collector:
        # one env step of each seed: [1] alone (already), [K, 1] together
        step = data if data.batch_size == (k,) else data.reshape(k)
        dones = _record(s, step, every.learning_starts)
        if counters.step > every.learning_starts:
            interval.update(every.updates_per_step)
        for m, done in zip(s.members, dones):
            if done:
                m.tracker.log_metrics(m.stats.finish(), counters.step)
        done = all(dones)  # lockstep: fixed-length episodes end together
        if done:
            counters.episodes += 1
        progress.update()
        if s.hook is not None:
            s.hook.step(counters.step)
        if counters.step % every.log_every == 0:
            interval.log(progress)
        if counters.step % every.checkpoint_every == 0:
            pending_checkpoint = True
        # Checkpoints wait for an episode boundary so that resuming restarts the env exactly.
        due = (pending_checkpoint or stop.signum is not None) and \
            counters.step < every.total_steps
        if due and not done and align is not None and not align_asked:
            align()
            align_asked = True
        if due and done:
            align_asked = False
            if interval.logs:
                interval.checked()
            paths = s.checkpoint()
            pending_checkpoint = False
            if stop.signum is not None:
                raise terminated(stop.signum, f"stopped by {signal.Signals(stop.signum).name} "
                                 f"at env step {counters.step}",
                                 resume=[p.parent for p in paths])
    if interval.logs:  # the last interval's updates, before the final checkpoint
        interval.checked()
