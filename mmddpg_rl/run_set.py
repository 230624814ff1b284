"""The runs one training loop drives: a lone (env, algo, seed) run, or K seeds of one
(env, algo) trained together (:mod:`mmddpg_rl.seed_batch`).

A run set says what differs between the two, and nothing else: how the env and the networks
are built, how the replay buffer is laid out, filled and sampled, how a checkpoint is
restored, what each member's checkpoint holds, and the loss the update runs. :func:`mmddpg_rl.trainer.train`
drives either through the same steps and the same loop.
"""

from __future__ import annotations

import os
from dataclasses import replace
from functools import cached_property

import torch
from omegaconf import DictConfig, ListConfig
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer

from .algorithms import Algorithm, Parts
from .checkpoint import BufferSnapshot, load_buffer, load_checkpoint
from .validation import validate
from .envs import make_env, task_from_config
from .errors import bad_value
from .resume import merge_batch_resume, merge_resume_config, one_seed
from .runtime import rng_state
from .seed_batch import SeedBatchLoss, SeedLayout, make_buffer, sample, stack_parts
from .storage import RowStorage
import numpy as np
from omegaconf import OmegaConf


def run_set(cfg: DictConfig, explicit=()) -> "LoneRun | SeedBatch":
    """The run set ``cfg`` asks for: ``seeds`` (more than one) or a list ``resume`` train
    seeds together; ``seeds=[s]`` is the lone run with ``seed=s``."""
    if cfg.get("seeds"):
        validate(cfg)
        if "seed" in (k.lstrip("+~") for k in explicit):
            raise bad_value("seed", cfg.seed, f"not given together with seeds={list(cfg.seeds)} "
                            "(seeds lists every seed to train)")
        if len(cfg.seeds) > 1:
            return SeedBatch(cfg)
        cfg = one_seed(cfg, cfg.seeds[0])  # one seed "together" is a plain run
    if isinstance(cfg.get("resume"), ListConfig | list):  # several seeds' checkpoints
        return SeedBatch(cfg, explicit)
    return LoneRun(cfg, explicit)


class LoneRun:
    """One (env, algo, seed) run; with ``cfg.resume``, continued from that checkpoint with
    the checkpoint's own config (:mod:`mmddpg_rl.resume`)."""

    tags: dict[str, str] = {}

    def __init__(self, cfg: DictConfig, explicit=()):
        self.resumed = None  # [(state, meta, path)] of the checkpoint resumed from
        if cfg.get("resume"):
            state, meta, path = load_checkpoint(cfg.resume)
            cfg = merge_resume_config(cfg, meta["config"], explicit)
            self.resumed = [(state, meta, path)]
        self.cfg = cfg

    size = 1

    @property
    def member_cfgs(self) -> list[DictConfig]:
        return [self.cfg]

    def build(self, algo: Algorithm, device: torch.device):
        cfg = self.cfg
        torch.manual_seed(cfg.seed)
        env = train_env(cfg, algo, device, seed=cfg.seed)
        check_replay_memory(cfg, env, device)
        with torch.device(device):  # networks, noise state and targets born on the device
            parts = algo.build(cfg, env)
        return env, parts

    def make_buffer(self, device: torch.device) -> TensorDictReplayBuffer:
        return TensorDictReplayBuffer(
            storage=RowStorage(self.cfg.buffer_size, device=device),
            batch_size=self.cfg.batch_size)

    @staticmethod
    def store(buffer: TensorDictReplayBuffer, rows: TensorDictBase) -> None:
        """``rows``: one env step, batch ``[1]``."""
        buffer.extend(rows)

    @staticmethod
    def sample(buffer: TensorDictReplayBuffer) -> TensorDictBase:
        return buffer.sample()

    def restore(self, loss, optimizer, buffer, env) -> tuple[dict | None, dict | None]:
        """Load the resumed checkpoint, if any: ``(its counters, its state)``."""
        if self.resumed is None:
            return None, None
        ((state, meta, path),) = self.resumed
        loss.load_state_dict(state["loss"])
        optimizer.load_state_dict(state["optimizer"])
        load_buffer(buffer, path / "buffer")
        env.base_env.set_reset_rng_state(meta["env_reset_rng"])
        return meta["counters"], state

    def learning_parts(self, parts: Parts) -> Parts:
        return parts

    def checkpoints(self, loss, optimizer, env, buffer, device) -> list[tuple]:
        """``[(state, meta, replay rows)]``: what the run's checkpoint holds now."""
        state = {"loss": loss.state_dict(), "optimizer": optimizer.state_dict(),
                 **rng_state(device)}
        meta = {"env_reset_rng": env.base_env.reset_rng_state()}
        return [(state, meta, BufferSnapshot.of(buffer))]

    def member_actor(self, algo: Algorithm, loss, i: int):
        return None  # the run's own user actor


class SeedBatch:
    """The seeds ``cfg.seeds`` of one (env, algo) together; one MLflow run per seed.

    Every seed starts from the networks and env stream it would have alone, is logged to its
    own run with the config of a lone run (``seed`` = that seed, ``seeds`` = null), and
    writes its own checkpoints in the single-run format, so any seed can be resumed alone
    with ``resume=<its checkpoint>``. The collection noise, the random warm-up actions and
    the minibatch indices come from one torch stream seeded from all the seeds: each seed
    gets its own draws from it (rows, not shared values).

    With ``cfg.resume`` a list of the seeds' checkpoints (all of one batch, at one step), the
    batch continues together, exactly as if never stopped.
    """

    def __init__(self, cfg: DictConfig, explicit=()):
        self.resumed = None
        if cfg.get("resume"):
            self.resumed = [load_checkpoint(path) for path in cfg.resume]
            cfg = merge_batch_resume(cfg, [meta for _, meta, _ in self.resumed], explicit)
        self.cfg = cfg

    @property
    def seeds(self) -> list[int]:
        return [int(s) for s in self.cfg.seeds]

    @property
    def size(self) -> int:
        return len(self.cfg.seeds)

    @property
    def tags(self) -> dict[str, str]:
        return {"seeds_trained_together": ",".join(map(str, self.seeds))}

    @cached_property
    def member_cfgs(self) -> list[DictConfig]:
        return [one_seed(self.cfg, seed) for seed in self.seeds]

    def build(self, algo: Algorithm, device: torch.device):
        cfg = self.cfg
        env = train_env(cfg, algo, device, seed=self.seeds, num_envs=self.size)
        check_replay_memory(cfg, env, device)
        specs = spec_env(cfg, algo, device)
        members = []
        with torch.device(device):
            for one in self.member_cfgs:  # each seed's networks as its lone run builds them
                torch.manual_seed(one.seed)
                members.append(algo.build(one, specs))
            parts = stack_parts(algo.build(cfg, specs), members)
        specs.close()
        self.layout = SeedLayout(parts)
        return env, parts

    def make_buffer(self, device: torch.device) -> TensorDictReplayBuffer:
        return make_buffer(self.cfg.buffer_size, self.cfg.batch_size, self.size, device=device)

    @staticmethod
    def store(buffer: TensorDictReplayBuffer, rows: TensorDictBase) -> None:
        """``rows``: one env step of every seed, batch ``[K]``: one buffer row, a column per
        seed."""
        buffer.extend(rows.unsqueeze(0))

    def sample(self, buffer: TensorDictReplayBuffer) -> TensorDictBase:
        """A minibatch per seed from its own column: ``[K, batch_size]``."""
        return sample(buffer, self.size)

    def restore(self, loss, optimizer, buffer, env) -> tuple[dict | None, dict | None]:
        """Seed the batch's shared stream; load the resumed checkpoints, if any."""
        torch.manual_seed(batch_seed(self.seeds))
        if self.resumed is None:
            return None, None
        states = [state for state, _, _ in self.resumed]
        stacked = self.layout.stack(states)
        loss.load_state_dict(stacked["loss"])
        optimizer.load_state_dict(stacked["optimizer"])
        # the seeds' single-run buffers side by side, in the batch buffer's columns
        BufferSnapshot.side_by_side([BufferSnapshot.load(path / "buffer")
                                     for _, _, path in self.resumed]).restore(buffer)
        env.base_env.set_reset_rng_state([meta["env_reset_rng"][0]
                                          for _, meta, _ in self.resumed])
        return self.resumed[0][1]["counters"], states[0]

    def learning_parts(self, parts: Parts) -> Parts:
        return replace(parts, loss=SeedBatchLoss(parts.loss))

    def checkpoints(self, loss, optimizer, env, buffer, device) -> list[tuple]:
        """Each seed's checkpoint in the single-run format: its slice of the networks and
        optimiser, its replay column, its env's RNG (the batch's torch RNG is shared)."""
        stacked = {"loss": loss.state_dict(), "optimizer": optimizer.state_dict()}
        rngs, env_rng = rng_state(device), env.base_env.reset_rng_state()
        return [({**self.layout.slice(stacked, i), **rngs}, {"env_reset_rng": [env_rng[i]]},
                 BufferSnapshot.of(buffer, column=i)) for i in range(self.size)]

    def member_actor(self, algo: Algorithm, loss, i: int):
        """A lone-run user actor holding seed i's trained parameters (for evaluation)."""
        cfg = self.member_cfgs[i]
        env = spec_env(cfg, algo)
        parts = algo.build(cfg, env)
        env.close()
        parts.loss.load_state_dict(self.layout.slice({"loss": loss.state_dict()}, i)["loss"])
        return parts.user_actor


def batch_seed(seeds: list[int]) -> int:
    """The torch seed of a batch's shared stream: a function of all its seeds."""

    return int(np.random.SeedSequence(seeds).generate_state(1)[0])


# --------------------------------------------------------------------------- envs
def buffer_keys(env) -> list:
    """The env's own keys, all a replay row holds."""
    keys = ["observation", *env.full_action_spec.keys(True, True)]
    nxt = ["observation", *env.full_reward_spec.keys(True, True),
           *env.full_done_spec.keys(True, True)]
    return keys + [("next", k) for k in nxt]


def check_replay_memory(cfg, env, device: torch.device) -> None:
    """Refuse, before any MLflow run exists, a replay buffer larger than this machine's
    memory (the device's, for a GPU run): its rows are the env's specs times
    ``buffer_size``."""
    fake = env.fake_tensordict().select(*buffer_keys(env))
    row = sum(v.numel() * v.element_size() for v in fake.values(True, True))
    if device.type == "cuda":
        total = torch.cuda.mem_get_info(device)[1]
    else:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if row * int(cfg.buffer_size) > total:
        raise bad_value("buffer_size", cfg.buffer_size,
                        f"at most {total // row} here: a transition of this run takes {row} "
                        f"bytes, so the buffer would need {row * int(cfg.buffer_size) / 2**30:.3g}"
                        f" GiB, and this {device.type} has {total / 2**30:.3g} GiB")


def run_task(cfg):
    """The task of the run's ``env`` config (its definition, with the run's overrides)."""

    env = cfg.env
    return task_from_config(OmegaConf.to_container(env, resolve=True)
                            if OmegaConf.is_config(env) else env)


def spec_env(cfg, algo, device="cpu"):
    """An env of the run's task that only lends its specs (to build networks from)."""
    return make_env(run_task(cfg), adversary_force=algo.uses_force, init_tracker=False,
                    device=str(device))


def train_env(cfg, algo, device, **instances):
    """The env the run trains in (``instances``: ``seed`` and, for a batch, ``num_envs``)."""
    env = cfg.env
    return make_env(run_task(cfg), gear_scale=env.gear_scale, damping_scale=env.damping_scale,
                    mass_scale=env.get("mass_scale", 1.0),
                    friction_scale=env.get("friction_scale", 1.0),
                    adversary_force=algo.uses_force, device=str(device), **instances)
