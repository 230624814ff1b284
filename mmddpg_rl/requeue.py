"""A requeued Slurm job resumes the run(s) it was training, by itself.

Slurm (and the submitit launcher, through ``scontrol requeue``) restarts a preempted or
timed-out job from its start with the same command, so without help it would open a new
MLflow run and train from step 0. Every run opened under Slurm is therefore tagged with its
job (``slurm_job``: the array task in a job array, as submitit runs a Hydra multirun); an attempt
whose ``SLURM_RESTART_COUNT`` is above 0 looks up this job's runs of its env, algo and seeds
(and Hydra job number, for a multirun inside one job) and continues them exactly as
``resume=`` would (the same code path: it only sets ``resume``).

Resumable: KILLED (SIGTERM: checkpointed at an episode boundary) and RUNNING (the previous
attempt died without ending its run: SIGKILL after Slurm's grace time, submitit's timeout
exit, a lost node; a restarted job's earlier attempt is gone, so nothing else writes to it),
from the newest checkpoint every seed of the run set holds intact. FAILED is not: the code
ended it on an error (diverged, an exception) that a rerun of the same state would meet
again. When this job's newest run of every seed is FINISHED (the job was requeued after its
training ended, e.g. while it evaluated or exited), there is nothing left to train: the
attempt says so and ends (:class:`AlreadyFinished`) rather than train a duplicate. An
explicit ``resume=`` wins; nothing found trains anew, said in one line.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path

from omegaconf import DictConfig, open_dict

from .checkpoint import checkpoint_steps, resolve_checkpoint
from .tracking import tracking_uri
from .errors import ConfigError, bad_value
from .tracking import open_store, retry

TAG = "slurm_job"
RESUMABLE = ("KILLED", "RUNNING")


class AlreadyFinished(Exception):
    """A requeued job whose runs all finished: nothing to train (``run_ids``, one per seed)."""

    def __init__(self, message: str, run_ids: list[str]):
        super().__init__(message)
        self.run_ids = run_ids


def slurm_job(environ: Mapping[str, str] = os.environ) -> str | None:
    """This process's Slurm job as ``[cluster/]job`` (``job_task`` in an array), or None."""
    if "SLURM_ARRAY_JOB_ID" in environ and "SLURM_ARRAY_TASK_ID" in environ:
        job = f"{environ['SLURM_ARRAY_JOB_ID']}_{environ['SLURM_ARRAY_TASK_ID']}"
    elif environ.get("SLURM_JOB_ID"):
        job = environ["SLURM_JOB_ID"]
    else:
        return None
    # job ids are unique per cluster only, and one tracking server may serve several
    cluster = environ.get("SLURM_CLUSTER_NAME")
    return f"{cluster}/{job}" if cluster else job


def restart_count(environ: Mapping[str, str] = os.environ) -> int:
    value = environ.get("SLURM_RESTART_COUNT", "0")
    try:
        return int(value)
    except ValueError:
        raise bad_value("SLURM_RESTART_COUNT", value, "an integer (Slurm's restart count)") \
            from None


def requeued(cfg: DictConfig, explicit: list[str], environ: Mapping[str, str] = os.environ
             ) -> tuple[DictConfig, list[str]]:
    """``(cfg, explicit)`` this attempt trains with: under Slurm, its runs tagged with the
    job; on a restart without ``resume``, resuming the job's runs when they can be."""
    job = slurm_job(environ)
    if job is None:
        return cfg, explicit
    with open_dict(cfg):
        cfg.mlflow.tags[TAG] = job
    restart = restart_count(environ)
    if restart == 0 or cfg.get("resume"):
        return cfg, explicit
    where = f"requeued Slurm job {job} (restart {restart})"
    runs, seeds = _job_runs(cfg, job), list(cfg.seeds or [cfg.seed])
    newest = _newest(runs, seeds)
    if newest and all(r.info.status == "FINISHED" for r in newest):
        ids = [r.info.run_id for r in newest]
        raise AlreadyFinished(f"{where}: run {', '.join(ids)} already FINISHED; nothing to "
                              f"train", ids)
    found = _resumable(runs, seeds)
    if found is None:
        print(f"{where}: no KILLED or RUNNING run of it with an intact checkpoint in "
              f"experiment {cfg.mlflow.experiment!r}; training anew", file=sys.stderr)
        return cfg, explicit
    run_ids, paths = found
    with open_dict(cfg):  # what `resume=<paths>` with the job's other overrides gives
        cfg.resume = paths[0] if len(paths) == 1 else paths
        cfg.seeds = None  # the checkpoints name their seeds
    print(f"{where}: resuming run {', '.join(run_ids)} from {', '.join(paths)}",
          file=sys.stderr)
    return cfg, [k for k in explicit if k.lstrip("+~") != "seeds"]


def _job_runs(cfg: DictConfig, job: str) -> list:
    """This job's runs of the config's env and algo, newest first."""
    client = open_store(tracking_uri(cfg.mlflow.tracking_uri))
    exp = retry(client.get_experiment_by_name, cfg.mlflow.experiment)
    if exp is None:
        return []
    query = (f"tags.{TAG} = '{job}' and tags.env = '{cfg.env.name}' and "
             f"tags.algo = '{cfg.algo.name}'")
    if "sweep_job" in cfg.mlflow.tags:  # a multirun inside one Slurm job: its jobs share it
        query += f" and tags.sweep_job = '{cfg.mlflow.tags.sweep_job}'"
    return retry(client.search_runs, [exp.experiment_id], query,
                 order_by=["attributes.start_time DESC"])


def _newest(runs: list, seeds: list[int], ok=lambda run: True) -> list | None:
    """Per seed, the newest of ``runs`` that is ``ok``; None when a seed has none."""
    chosen = []
    for seed in seeds:
        run = next((r for r in runs if r.data.tags.get("seed") == str(seed) and ok(r)), None)
        if run is None:
            return None
        chosen.append(run)
    return chosen


def _resumable(runs: list, seeds: list[int]) -> tuple[list[str], list[str]] | None:
    """``(run ids, checkpoint dirs)``: per seed the newest resumable run of ``runs``, at the
    newest step every one of them holds intact (a kill between the seeds' writes leaves
    the last step to some only)."""
    chosen = _newest(runs, seeds, lambda r: r.info.status in RESUMABLE
                     and r.data.tags.get("checkpoint_dir")
                     and checkpoint_steps(r.data.tags["checkpoint_dir"]))
    if chosen is None:
        return None
    roots = [Path(r.data.tags["checkpoint_dir"]) for r in chosen]
    steps = set.intersection(*({p.name for p in checkpoint_steps(root)} for root in roots))
    for step in sorted(steps, reverse=True):
        try:
            paths = [str(resolve_checkpoint(root / step)) for root in roots]
        except ConfigError:
            continue
        return [r.info.run_id for r in chosen], paths
    return None
