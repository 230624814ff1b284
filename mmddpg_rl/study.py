"""The paper's whole study: every (env, algo, seed) trained, then evaluated, restartably.

The MLflow store is the only state. A run belongs to the study through its tags (``study``,
``env``, ``algo``, ``seed``); on every invocation each combination is classified as

- ``done``     — a FINISHED run evaluated on both protocols with the study's episode count:
  skipped;
- ``evaluate`` — FINISHED but not (fully) evaluated: ``recipes/evaluate.py run_id=...``;
- ``resume``   — an interrupted run with a local checkpoint: ``recipes/train.py resume=...``;
- ``train``    — nothing usable: a new ``recipes/train.py`` run with ``evaluate_at_end``.

Runs trained with another ``total_steps`` are not the study's. Each job is its own process
(``jobs`` at a time), so stopping the study loses at most the work since each running job's
last checkpoint.

With ``seeds_together`` (the default) the seeds of one (env, algo) that are to be trained
anew go to one job, ``recipes/train.py seeds=[...]``: they train together in one process
(stacked networks, one batched update; see :mod:`mmddpg_rl.seed_batch`), each still its own
MLflow run with its own checkpoints; seeds of one batch stopped at one checkpoint step resume
together (``resume=[...]``), any other interrupted seed alone.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

from mlflow.tracking import MlflowClient

from .checkpoint import resolve_checkpoint
from .config import PROJECT_ROOT, tracking_uri
from .errors import ConfigError, bad_value
from .tracking import _retry, ensure_experiment

RECIPES = PROJECT_ROOT / "recipes"


@dataclass
class Job:
    env: str
    algo: str
    seed: int
    action: str  # done | evaluate | resume | train
    run_id: str | None = None
    checkpoint: str | None = None
    seeds: tuple[int, ...] = ()  # a job of several seeds trained together
    batch: str | None = None  # resume: the seeds its run was trained together with
    step: str | None = None  # resume: its latest checkpoint
    checkpoints: tuple[str, ...] = ()  # a batch resume: every seed's checkpoint root

    @property
    def name(self) -> str:
        if len(self.seeds) > 1:
            return f"{self.env}/{self.algo}/seeds{','.join(map(str, self.seeds))}"
        return f"{self.env}/{self.algo}/seed{self.seed}"


def together(jobs: list[Job]) -> list[Job]:
    """The ``train`` jobs of each (env, algo) merged into one job of all their seeds, and
    the ``resume`` jobs of seeds stopped together (one batch, one step) into one resume."""
    out, merged = [], {}
    for job in jobs:
        if job.action == "train":
            key = (job.env, job.algo, "train")
        elif job.action == "resume" and job.batch:
            key = (job.env, job.algo, "resume", job.batch, job.step)
        else:
            out.append(job)
            continue
        if key in merged:
            merged[key].seeds += (job.seed,)
            merged[key].checkpoints += (job.checkpoint,)
        else:
            merged[key] = replace(job, seeds=(job.seed,), checkpoints=(job.checkpoint,))
            out.append(merged[key])
    return out


def validate_study(cfg) -> None:
    from .algorithms import REGISTRY
    from .envs import TASKS

    for env in cfg.envs:
        if env not in TASKS:
            raise bad_value("envs", list(cfg.envs), f"names from {sorted(TASKS)}")
    for algo in cfg.algos:
        if algo not in REGISTRY:
            raise bad_value("algos", list(cfg.algos), f"names from {sorted(REGISTRY)}")
    for key in ("seeds", "total_steps", "jobs", "torch_threads"):
        if not isinstance(cfg[key], int) or cfg[key] < 1:
            raise bad_value(key, cfg[key], "an integer >= 1")
    if not cfg.name or "'" in cfg.name:
        raise bad_value("name", cfg.name, "a non-empty name without quotes")


def study_parent(client: MlflowClient, exp_id: str, name: str) -> str:
    found = client.search_runs([exp_id], f"tags.study = '{name}' and tags.study_parent = 'true'")
    if found:
        return found[0].info.run_id
    return _retry(client.create_run, exp_id, run_name=f"study {name}",
                  tags={"study": name, "study_parent": "true"}).info.run_id


def plan(client: MlflowClient, exp_id: str, cfg) -> list[Job]:
    runs = client.search_runs([exp_id], f"tags.study = '{cfg.name}'", max_results=50000)
    by_key: dict[tuple, list] = {}
    for r in runs:
        t = r.data.tags
        if t.get("study_parent") == "true":
            continue
        by_key.setdefault((t.get("env"), t.get("algo"), t.get("seed")), []).append(r)
    jobs = []
    for env, algo, seed in itertools.product(cfg.envs, cfg.algos, range(cfg.seeds)):
        candidates = sorted(by_key.get((env, algo, str(seed)), []),
                            key=lambda r: r.info.start_time, reverse=True)
        job = Job(env, algo, seed, "train")
        for r in candidates:
            status, tags = r.info.status, r.data.tags
            if r.data.params.get("total_steps") != str(cfg.total_steps):
                continue  # another training budget: not this study's run
            if status == "FINISHED" and tags.get("evaluated") == "true" and _full_eval(tags, cfg):
                job = Job(env, algo, seed, "done", r.info.run_id)
                break
            if status == "FINISHED":
                job = Job(env, algo, seed, "evaluate", r.info.run_id)
                break
            ckpt_dir = tags.get("checkpoint_dir")
            if ckpt_dir and Path(ckpt_dir).exists():
                try:
                    ckpt = resolve_checkpoint(ckpt_dir)
                except ConfigError:
                    continue
                job = Job(env, algo, seed, "resume", r.info.run_id, str(ckpt.parent),
                          batch=tags.get("seeds_trained_together"), step=ckpt.name)
                break
        jobs.append(job)
    return jobs


def _full_eval(tags: dict, cfg) -> bool:
    """Both protocols, with the episode count this study asks for."""
    wanted = str(cfg.eval_episodes or "paper")
    return (tags.get("eval_protocols") == "disturbance,mismatch"
            and tags.get("eval_episodes") == wanted)


def command(job: Job, cfg, uri: str, parent: str) -> list[str]:
    common = [f"mlflow.tracking_uri={uri}", f"mlflow.experiment={cfg.mlflow.experiment}"]
    if job.action == "evaluate":
        args = [f"run_id={job.run_id}", "progress=false", *common]
        if cfg.eval_episodes:
            args.append(f"episodes={cfg.eval_episodes}")
        return [sys.executable, str(RECIPES / "evaluate.py"), *args]
    if job.action == "resume":
        resume = (f"resume=[{','.join(job.checkpoints)}]" if len(job.checkpoints) > 1
                  else f"resume={job.checkpoint}")
        return [sys.executable, str(RECIPES / "train.py"), resume,
                "progress=log", f"torch_threads={cfg.torch_threads}"]
    seed = (f"seeds=[{','.join(map(str, job.seeds))}]" if len(job.seeds) > 1
            else f"seed={job.seed}")
    args = [f"env={job.env}", f"algo={job.algo}", seed,
            f"total_steps={cfg.total_steps}", "evaluate_at_end=true", "progress=log",
            f"torch_threads={cfg.torch_threads}", f"+mlflow.tags.study={cfg.name}",
            f"mlflow.parent_run_id={parent}", *common]
    if cfg.eval_episodes:
        args.append(f"eval_episodes={cfg.eval_episodes}")
    return [sys.executable, str(RECIPES / "train.py"), *args, *cfg.train_overrides]


def run_study(cfg, log_dir: Path) -> list[Job]:
    """Bring the study to completion; returns the plan it started from."""
    validate_study(cfg)
    uri = tracking_uri(cfg.mlflow.tracking_uri)
    exp_id = ensure_experiment(uri, cfg.mlflow.experiment)
    client = MlflowClient(tracking_uri=uri)
    parent = study_parent(client, exp_id, cfg.name)
    jobs = plan(client, exp_id, cfg)
    todo = [j for j in jobs if j.action != "done"]
    if cfg.get("seeds_together", True):
        todo = together(todo)
    counts = {a: sum(j.action == a for j in jobs) for a in ("done", "evaluate", "resume", "train")}
    print(f"study {cfg.name!r}: {len(jobs)} runs — " +
          ", ".join(f"{n} {a}" for a, n in counts.items()), flush=True)
    if cfg.dry_run or not todo:
        for j in todo:
            print(f"  would {j.action}: {j.name}")
        return jobs
    log_dir.mkdir(parents=True, exist_ok=True)
    failures = []

    def execute(item):
        i, job = item
        log = log_dir / (job.name.replace("/", "-") + ".log")
        start = time.time()
        print(f"[{i + 1}/{len(todo)}] {job.action} {job.name} (log: {log})", flush=True)
        with open(log, "a") as out:
            rc = subprocess.call(command(job, cfg, uri, parent), stdout=out,
                                 stderr=subprocess.STDOUT, cwd=PROJECT_ROOT)
        status = "ok" if rc == 0 else f"FAILED (exit {rc})"
        print(f"[{i + 1}/{len(todo)}] {job.name}: {status} in {time.time() - start:.0f}s",
              flush=True)
        if rc != 0:
            failures.append(job)

    with ThreadPoolExecutor(max_workers=cfg.jobs) as pool:
        list(pool.map(execute, enumerate(todo)))
    if failures:
        raise RuntimeError(f"{len(failures)} study jobs failed: "
                           + ", ".join(j.name for j in failures) + f"; logs in {log_dir}")
    _retry(client.set_terminated, parent, "FINISHED")
    return jobs
