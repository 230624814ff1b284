"""The one training loop shared by every algorithm.

make env → build the algorithm's parts (registry) → replay buffer, optimiser, soft updates →
collector → for each env step: store, update, log, checkpoint. What differs between
algorithms lives in their loss and in :mod:`mmddpg_rl.algorithms`, never here.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives.utils import ValueEstimators

from .algorithms import Parts, get_algorithm
from .checkpoint import load_checkpoint, save_checkpoint
from .config import PROJECT_ROOT, validate
from .envs import USER_ACTION, make_env
from .errors import ConfigError
from .objectives import FusedSoftUpdate
from .objectives.action_robust import USER_POLICY_ACTION
from .progress import Progress
from .tracking import RunTracker

# Settings a resumed run may change; everything else comes from the checkpoint's config.
RESUME_OVERRIDABLE = ("total_steps", "progress", "torch_threads", "log_every",
                      "checkpoint_every", "keep_checkpoints", "evaluate_at_end", "eval_episodes")


@dataclass
class Counters:
    step: int = 0  # env steps taken
    updates: int = 0  # gradient steps taken
    episodes: int = 0


class EpisodeStats:
    """Running sums of the current episode; finished episodes go to ``recent``."""

    def __init__(self, gamma: float):
        self.gamma = gamma
        self.recent: deque[float] = deque(maxlen=20)
        self._zero()

    def _zero(self):
        self.action_gap = 0.0
        self.cost = 0.0
        self.discounted = 0.0
        self.force_norm = 0.0
        self.length = 0

    def add(self, cost: float, disturbance_cost: float, action_gap: float = 0.0) -> None:
        self.action_gap += action_gap
        self.cost += cost
        self.discounted += self.gamma ** self.length * cost
        self.force_norm += disturbance_cost ** 0.5
        self.length += 1

    def finish(self) -> dict[str, float]:
        out = {
            "train/episode_cost": self.cost,
            "train/episode_discounted_cost": self.discounted,
            "train/episode_force_norm": self.force_norm / max(self.length, 1),
            # action-robust baselines: how far the executed action is from the user's own
            "train/episode_action_perturbation": self.action_gap / max(self.length, 1),
        }
        self.recent.append(self.discounted)
        self._zero()
        return out


def _merge_resume_config(cfg: DictConfig, stored: dict, explicit: Iterable[str]) -> DictConfig:
    """The checkpoint's config, with the settings the user set explicitly for this attempt."""
    merged = OmegaConf.create(stored)
    merged.resume = cfg.resume
    for key in explicit:
        key = key.lstrip("+~")
        if key in ("resume", "hydra") or key.startswith("hydra."):
            continue
        if key not in RESUME_OVERRIDABLE:
            if OmegaConf.select(cfg, key) != OmegaConf.select(merged, key):
                raise ConfigError(
                    f"{key}={OmegaConf.select(cfg, key)!r} cannot change on resume (the run "
                    f"has {OmegaConf.select(merged, key)!r}); only {list(RESUME_OVERRIDABLE)} can"
                )
            continue
        merged[key] = cfg[key]
    return merged


def _buffer_keys(env) -> list:
    keys = ["observation", *env.full_action_spec.keys(True, True)]
    nxt = ["observation", *env.full_reward_spec.keys(True, True), *env.full_done_spec.keys(True, True)]
    return keys + [("next", k) for k in nxt]


def make_optimizer(parts: Parts) -> torch.optim.Optimizer:
    groups = [{"params": p, "lr": lr, "name": g} for g, (p, lr) in parts.groups.items()]
    # fused Adam: one kernel per group instead of a loop over tensors
    return torch.optim.Adam(groups, fused=True)


def train(cfg: DictConfig, explicit: Iterable[str] = ()) -> str:
    """Train one (env, algo, seed) run; returns its MLflow run id.

    With ``cfg.resume`` the run continues from that checkpoint with the checkpoint's own
    config; ``explicit`` names the keys the user set for this attempt (the recipe passes
    Hydra's command-line overrides), of which only ``RESUME_OVERRIDABLE`` may differ.
    """
    resume_state = resume_meta = None
    if cfg.get("resume"):
        resume_state, resume_meta, ckpt_path = load_checkpoint(cfg.resume)
        cfg = _merge_resume_config(cfg, resume_meta["config"], explicit)
    validate(cfg)
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    algo = get_algorithm(cfg.algo.name)

    torch.manual_seed(cfg.seed)
    env = make_env(cfg.env.name, seed=cfg.seed, gear_scale=cfg.env.gear_scale,
                   damping_scale=cfg.env.damping_scale, adversary_force=algo.uses_force,
                   body=cfg.env.body, arm_joints=cfg.env.arm_joints)
    parts = algo.build(cfg, env)
    loss = parts.loss
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.algo.gamma)
    optimizer = make_optimizer(parts)
    updater = FusedSoftUpdate(loss, tau=cfg.algo.tau)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size),
                                    batch_size=cfg.batch_size)
    keys = _buffer_keys(env)
    counters = Counters()

    if resume_state is not None:
        loss.load_state_dict(resume_state["loss"])
        optimizer.load_state_dict(resume_state["optimizer"])
        buffer.loads(ckpt_path / "buffer")
        counters = Counters(**resume_meta["counters"])
        env.base_env.set_reset_rng_state(resume_meta["env_reset_rng"])

    tracker = RunTracker(
        cfg.mlflow.tracking_uri, cfg.mlflow.experiment,
        run_id=resume_meta["run_id"] if resume_meta else None,
        run_name=cfg.mlflow.run_name or f"{cfg.env.name}-{cfg.algo.name}-s{cfg.seed}",
        tags={"env": cfg.env.name, "algo": cfg.algo.name, "seed": str(cfg.seed),
              **dict(cfg.mlflow.tags),
              **({"mlflow.parentRunId": cfg.mlflow.parent_run_id}
                 if cfg.mlflow.get("parent_run_id") else {})},
    )
    ckpt_root = Path(cfg.checkpoint_dir or PROJECT_ROOT / "checkpoints") / tracker.run_id
    if not tracker.resumed:
        tracker.log_params(OmegaConf.to_container(cfg, resolve=True))
        tracker.client.log_text(tracker.run_id, OmegaConf.to_yaml(cfg), "config.yaml")
    tracker.set_tags({"checkpoint_dir": str(ckpt_root)})

    remaining = cfg.total_steps - counters.step
    progress = Progress(cfg.total_steps, counters.step, cfg.progress,
                        desc=f"{cfg.env.name}/{cfg.algo.name}/s{cfg.seed}")
    stats = EpisodeStats(cfg.algo.gamma)

    def checkpoint(final: bool = False) -> Path:
        tracker.flush()
        state = {"loss": loss.state_dict(), "optimizer": optimizer.state_dict(),
                 "torch_rng": torch.get_rng_state()}
        meta = {"run_id": tracker.run_id, "counters": vars(counters),
                "env_reset_rng": env.base_env.reset_rng_state(),
                "config": OmegaConf.to_container(cfg, resolve=True), "final": final}
        path = save_checkpoint(ckpt_root, counters.step, state, meta, buffer, cfg.keep_checkpoints)
        name = "final" if final else path.name
        for f in ("state.pt", "meta.json"):
            tracker.log_artifact(path / f, f"checkpoints/{name}")
        return path

    try:
        if remaining > 0:
            collector = Collector(
                env, parts.policy, frames_per_batch=1, total_frames=remaining,
                init_random_frames=max(0, cfg.learning_starts - counters.step),
            )
            if resume_state is not None:
                torch.set_rng_state(resume_state["torch_rng"])
            _loop(cfg, parts, collector, buffer, keys, optimizer, updater, counters, stats,
                  tracker, progress, checkpoint)
            collector.shutdown()
        final = checkpoint(final=True)
        if cfg.evaluate_at_end:
            _evaluate_at_end(cfg, parts, final, tracker)
        tracker.finish("FINISHED")
    except KeyboardInterrupt:
        tracker.finish("KILLED")
        raise
    except Exception:
        tracker.finish("FAILED")
        raise
    finally:
        progress.close()
        env.close(raise_if_closed=False)
    return tracker.run_id


def _step(optimizer, out: dict, keys) -> None:
    losses = [out[k] for k in keys if k in out]
    if not losses:
        return
    optimizer.zero_grad(set_to_none=True)
    sum(losses).backward()
    optimizer.step()  # groups whose grads stay None (another phase's) are skipped


def update(parts: Parts, optimizer, updater, batch, index: int) -> TensorDict:
    """One gradient step: critics first, then the actors against the updated critics.

    This is the order of the paper's algorithms (and of CleanRL's and SB3's DDPG). Within a
    phase the active ``loss_*`` entries touch disjoint parameters, so one backward serves
    them all. Then every target moves by τ.
    """
    active = parts.active_losses(index)
    critic = parts.loss.critic_losses(batch)
    _step(optimizer, critic, active)
    actor = parts.loss.actor_losses(batch)
    _step(optimizer, actor, active)
    updater.step()
    return TensorDict({k: v.detach() for k, v in {**critic, **actor}.items()}, batch_size=[])


def _evaluate_at_end(cfg, parts, final: Path, tracker) -> None:
    import json

    from .run_evaluation import evaluate_tracked_run

    tracker.flush()
    meta = json.loads((final / "meta.json").read_text())
    evaluate_tracked_run(parts.user_actor, meta, uri=tracker.uri, out_dir=final / "eval",
                         episodes=cfg.eval_episodes, seed=0, progress=progress_bar(cfg))


def progress_bar(cfg) -> bool:
    import sys

    return cfg.progress == "bar" or (cfg.progress == "auto" and sys.stderr.isatty())


def _loop(cfg, parts, collector, buffer, keys, optimizer, updater, counters, stats, tracker,
          progress, checkpoint) -> None:
    loss = parts.loss
    logs: list[TensorDict] = []
    pending_checkpoint = False
    t_last, step_last = time.perf_counter(), counters.step
    # plain ints: reading a DictConfig costs ~35 µs, four times per step
    learning_starts, updates_per_step = int(cfg.learning_starts), int(cfg.updates_per_step)
    log_every, checkpoint_every = int(cfg.log_every), int(cfg.checkpoint_every)
    total_steps = int(cfg.total_steps)
    for data in collector:
        buffer.extend(data.select(*keys))
        counters.step += 1
        nxt = data.get("next")
        gap = 0.0
        if USER_POLICY_ACTION in data.keys(True):
            gap = (data.get(USER_ACTION) - data.get(USER_POLICY_ACTION)).norm(dim=-1).mean().item()
        stats.add(nxt.get("cost").item(), nxt.get("disturbance_cost").item(), gap)
        done = bool(nxt.get("done").any())

        if counters.step > learning_starts:
            for _ in range(updates_per_step):
                logs.append(update(parts, optimizer, updater, buffer.sample(), counters.updates))
                counters.updates += 1

        if done:
            counters.episodes += 1
            tracker.log_metrics(stats.finish(), counters.step)
        progress.update()
        if counters.step % log_every == 0:
            now = time.perf_counter()
            metrics = {"train/steps_per_second": (counters.step - step_last) / (now - t_last),
                       "train/episodes": counters.episodes, "train/updates": counters.updates}
            if logs:
                mean = torch.stack(logs).float().mean(dim=0)
                metrics.update({f"train/{k}": v.item() for k, v in mean.items()})
                logs = []
            tracker.log_metrics(metrics, counters.step)
            tracker.flush()
            recent = sum(stats.recent) / max(len(stats.recent), 1)
            progress.report(counters.step, {"steps/s": metrics["train/steps_per_second"],
                                            "ep_disc_cost": recent})
            t_last, step_last = now, counters.step
        if counters.step % checkpoint_every == 0:
            pending_checkpoint = True
        # Checkpoints wait for an episode boundary so that resuming restarts the env exactly.
        if pending_checkpoint and done and counters.step < total_steps:
            checkpoint()
            pending_checkpoint = False
