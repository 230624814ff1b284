"""The paper's whole study: every (env, algo, seed) trained, then evaluated, restartably.

The MLflow store is the only state. A run belongs to the study through its tags (``study``,
``env``, ``algo``, ``seed``); on every invocation each combination is classified as

- ``done``     — a FINISHED run evaluated on both protocols with the study's episode count
  (with ``protocols=[disturbance,mismatch,attack]`` also attacked at the study's ``attack``
  settings, tag ``eval_attack``): skipped;
- ``evaluate`` — FINISHED but not (fully) evaluated: ``recipes/evaluate.py run_id=...`` on
  the protocols it lacks (a run done for the paper's two only gets ``protocols=[attack]``;
  a study with ``mass_friction``, RARL's test conditions, evaluates it the same way, after
  training's own evaluation of the paper's two);
- ``resume``   — an interrupted run with a local checkpoint: ``recipes/train.py resume=...``;
- ``train``    — nothing usable: a new ``recipes/train.py`` run with ``evaluate_at_end``.

Runs trained with another ``total_steps`` are not the study's.

With a results bundle (``bundle=``, :mod:`mmddpg_rl.bundle`) the bundle is state too: a
combination bundled with the study's ``total_steps`` and episode count is ``done`` without
looking at the store (so a study continues on another machine from a committed bundle), and
each (env, algo) batch is exported to the bundle as soon as its job finishes (runs already
done in the store but missing from the bundle are exported before anything trains). A
bundled run that lacks only the attack evaluation, with no run of its own in the store, is
attacked in the bundle (``recipes/bundle.py attack``) rather than trained again.
``bundle=auto`` (the default) is ``results/<name>`` when that directory exists, else none. Each job is its own process
(``jobs`` at a time), so stopping the study loses at most the work since each running job's
last checkpoint.

With ``seeds_together`` (the default) the seeds of one (env, algo) that are to be trained
anew go to one job, ``recipes/train.py seeds=[...]``: they train together in one process
(stacked networks, one batched update; see :mod:`mmddpg_rl.seed_batch`), each still its own
MLflow run with its own checkpoints; seeds of one batch stopped at one checkpoint step resume
together (``resume=[...]``), any other interrupted seed alone. ``batch_seeds=B`` trains them
in fixed blocks of B seeds instead (seeds 0..B-1, B..2B-1, ...), and ``only_seeds=[...]``
limits an invocation to some seeds: together they cut a study into pieces that each fit a
sitting (a 10-seed MMDDPG batch takes ~4.5 h on a slow 2-core host) while a seed's batch
mates, and so its numbers, stay the same however the pieces are run.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from .algorithms import REGISTRY
from .bundle import export_study
from .bundle_format import read_manifest, read_runs
from .bundle_write import default_bundle_dir
from .checkpoint import resolve_checkpoint
from .config import PROJECT_ROOT
from .envs import TASKS
from .errors import ConfigError, bad_value
from .evaluation import PAPER_PROTOCOLS as _PAPER
from .run_evaluation import attack_settings
# the run tags a study sets, re-exported for the callers that import them from here
from .run_tags import (ATTACK_TAG, ATTACKED_TOGETHER_TAG, attack_current, attack_tag,
                       bundled_attack_metrics, study_parent)
from .runtime import check_torch_threads, resolve_torch_threads
from .tracking import ensure_experiment, retry, tracking_uri

RECIPES = PROJECT_ROOT / "recipes"
#: The environment variable naming the executable a study's jobs start with, in place of this
#: interpreter: a wrapper (``nice``, a scheduler's launcher) or the test suite's, which forks
#: each job from a process with the imports done (tests/zygote_exec.py). Called as
#: ``<it> recipes/<recipe>.py <overrides>``, as the interpreter would be.
JOB_PYTHON = "MMDDPG_JOB_PYTHON"
PAPER_PROTOCOLS = _PAPER  # the paper's two, always evaluated
#: what a study may evaluate, in the order it does: the paper's two, RARL's test conditions
#: (mass × friction, evaluated after training like the attack) and the trained attacker
STUDY_PROTOCOLS = (*_PAPER, "mass_friction", "attack")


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
    in_bundle: bool = False  # done / evaluate: the results bundle's run (not the store's)
    protocols: tuple[str, ...] = ()  # evaluate: the protocols the run lacks

    @property
    def name(self) -> str:
        if len(self.seeds) > 1:
            return f"{self.env}/{self.algo}/seeds{','.join(map(str, self.seeds))}"
        return f"{self.env}/{self.algo}/seed{self.seed}"


def together(jobs: list[Job], batch_seeds: int | None = None) -> list[Job]:
    """The ``train`` jobs of each (env, algo) merged into one job of all their seeds (with
    ``batch_seeds``: of the seeds in each block ``b*batch_seeds .. (b+1)*batch_seeds - 1``,
    so a seed's batch mates never depend on what was already done), and the ``resume``
    jobs of seeds stopped together (one batch, one step) into one resume."""
    out, merged = [], {}
    for job in jobs:
        if job.action == "train":
            block = job.seed // batch_seeds if batch_seeds else 0
            key = (job.env, job.algo, "train", block)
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
    for key in ("envs", "algos"):
        if not cfg[key]:
            raise bad_value(key, list(cfg[key] or []), "a non-empty list of names")
    for env in cfg.envs:
        if env not in TASKS:
            raise bad_value("envs", list(cfg.envs), f"names from {sorted(TASKS)}")
    for algo in cfg.algos:
        if algo not in REGISTRY:
            raise bad_value("algos", list(cfg.algos), f"names from {sorted(REGISTRY)}")
    for key in ("seeds", "total_steps", "jobs"):
        if not isinstance(cfg[key], int) or cfg[key] < 1:
            raise bad_value(key, cfg[key], "an integer >= 1")
    check_torch_threads(cfg.torch_threads, minimum=1)
    batch = cfg.get("batch_seeds")
    if batch is not None and (not isinstance(batch, int) or batch < 1):
        raise bad_value("batch_seeds", batch, "null (all of an (env, algo)'s seeds in one "
                        "batch) or an integer >= 1")
    only = cfg.get("only_seeds")
    if only is not None and (not len(only) or any(not 0 <= s < cfg.seeds for s in only)):
        raise bad_value("only_seeds", list(only), f"null or a non-empty list of seeds from "
                        f"0 to {cfg.seeds - 1} (seeds={cfg.seeds})")
    name = cfg.name
    if not isinstance(name, str) or not name or "'" in name or '"' in name or "/" in name \
            or "\\" in name or name in (".", "..") or name.startswith("."):
        # it names results/<name> and a tag filter: one plain directory name, no quotes
        raise bad_value("name", name, "a non-empty name without quotes, slashes or a "
                        "leading dot (it becomes results/<name>)")
    episodes = cfg.get("eval_episodes")
    if episodes is not None and (isinstance(episodes, bool) or not isinstance(episodes, int)
                                 or episodes < 1):
        raise bad_value("eval_episodes", episodes, "null (the paper's counts) or an integer "
                        ">= 1")
    protocols = list(cfg.get("protocols") or PAPER_PROTOCOLS)
    if len(set(protocols)) != len(protocols) or not (
            set(PAPER_PROTOCOLS) <= set(protocols) <= set(STUDY_PROTOCOLS)):
        raise bad_value("protocols", protocols, "[disturbance, mismatch] (the paper's study), "
                        "and mass_friction (RARL's test conditions) and/or attack (the trained "
                        "attacker, docs/attack.md) beside them, each once")
    if attacking(cfg):
        attack_settings(attack_node(cfg), 0)  # one line for a bad setting


def wanted_protocols(cfg) -> tuple[str, ...]:
    """The protocols a run of this study is evaluated on, in a fixed order."""
    asked = set(cfg.get("protocols") or PAPER_PROTOCOLS) | set(PAPER_PROTOCOLS)
    return tuple(p for p in STUDY_PROTOCOLS if p in asked)


def after_training(cfg) -> tuple[str, ...]:
    """What a study evaluates beyond what training's own end-of-run evaluation plays (the
    paper's two): a separate evaluation of each new run, right after its training."""
    return tuple(p for p in wanted_protocols(cfg) if p not in PAPER_PROTOCOLS)


def attacking(cfg) -> bool:
    return "attack" in (cfg.get("protocols") or PAPER_PROTOCOLS)


def attack_node(cfg) -> dict:
    """The study's ``attack`` settings as ``recipes/evaluate.py``'s ``attack`` node takes
    them (a study config without one, like an ablation's piece: the defaults)."""
    node = cfg.get("attack")
    return dict(OmegaConf.to_container(node) if node is not None else {})


def missing_protocols(tags: Mapping, metrics: Mapping, cfg, env: str) -> tuple[str, ...]:
    """What an evaluated run still lacks for this study: the paper's two (with the study's
    episode count), mass × friction when the study has it (likewise), and the attack at
    the study's settings when the study has it."""
    wanted = [p for p in wanted_protocols(cfg) if p != "attack"]
    if _full_eval(tags, cfg):
        done = set((tags.get("eval_protocols") or "").split(","))
        out = tuple(p for p in wanted if p not in done)
    else:  # one episode count for all of them (the run's eval_episodes tag)
        out = tuple(wanted)
    if attacking(cfg) and not attack_current(tags, metrics, attack_node(cfg), env):
        out += ("attack",)
    return out


def resolve_bundle(cfg) -> Path | None:
    value = cfg.get("bundle")
    if value is None:
        return None
    if value == "auto":
        auto = default_bundle_dir(cfg.name)
        return auto if auto.is_dir() else None
    return Path(value)


def bundled(bundle: Path | None, cfg) -> dict[tuple[str, str, str], dict]:
    """The bundle's runs trained and evaluated on the paper's protocols as this study asks,
    by (env, algo, seed); ``plan`` checks their attack evaluation."""
    manifest = None if bundle is None else bundle / "manifest.json"
    if manifest is None or not (manifest.exists() or manifest.is_symlink()):  # a link: refused
        return {}
    have = read_manifest(bundle)["study"]
    if have != cfg.name:
        raise bad_value("bundle", str(bundle), f"a bundle of study {cfg.name!r} (it holds "
                        f"study {have!r})")
    return {(r["env"], r["algo"], str(r["seed"])): r for r in read_runs(bundle)
            if r["params"].get("total_steps") == str(cfg.total_steps)
            and _full_eval(r["tags"], cfg)}


def plan(client: MlflowClient, exp_id: str, cfg, in_bundle: dict | None = None) -> list[Job]:
    """Every (env, algo, seed)'s next action; ``in_bundle`` (from ``bundled``) are done
    unless the study attacks and they lack that evaluation."""
    in_bundle = in_bundle or {}
    runs = client.search_runs([exp_id], f"tags.study = '{cfg.name}'", max_results=50000)
    by_key: dict[tuple, list] = {}
    for r in runs:
        t = r.data.tags
        if t.get("study_parent") == "true":
            continue
        by_key.setdefault((t.get("env"), t.get("algo"), t.get("seed")), []).append(r)
    jobs = []
    seeds = sorted(set(cfg.get("only_seeds") or range(cfg.seeds)))
    for env, algo, seed in itertools.product(cfg.envs, cfg.algos, seeds):
        candidates = sorted(by_key.get((env, algo, str(seed)), []),
                            key=lambda r: r.info.start_time, reverse=True)
        job = Job(env, algo, seed, "train")
        packed = in_bundle.get((env, algo, str(seed)))
        if packed is not None:
            bundle_lacks = missing_protocols(packed["tags"], bundled_attack_metrics(packed), cfg,
                                             env)
            if not bundle_lacks:
                jobs.append(Job(env, algo, seed, "done", packed["run_id"], in_bundle=True))
                continue
        for r in candidates:
            status, tags = r.info.status, r.data.tags
            if r.data.params.get("total_steps") != str(cfg.total_steps):
                continue  # another training budget: not this study's run
            if status == "FINISHED":
                lacks = (missing_protocols(tags, r.data.metrics, cfg, env)
                         if tags.get("evaluated") == "true" else wanted_protocols(cfg))
                job = Job(env, algo, seed, "evaluate" if lacks else "done", r.info.run_id,
                          protocols=lacks)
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
        if packed is not None and job.action == "train":
            # the bundle holds the trained policy and lacks only its attack: attack it there
            elsewhere = [p for p in bundle_lacks if p != "attack"]
            if elsewhere:
                raise bad_value("protocols", list(wanted_protocols(cfg)), f"protocols the "
                                f"bundle's runs have ({env}/{algo}/seed{seed} lacks "
                                f"{', '.join(elsewhere)} and has no run in the store: a "
                                "bundled run is attacked in place, never evaluated there)")
            job = Job(env, algo, seed, "evaluate", packed["run_id"], in_bundle=True,
                      protocols=bundle_lacks)
        jobs.append(job)
    return jobs


def _full_eval(tags: dict, cfg) -> bool:
    """Both protocols, with the episode count this study asks for."""
    wanted = str(cfg.eval_episodes or "paper")
    done = set((tags.get("eval_protocols") or "").split(","))
    return set(PAPER_PROTOCOLS) <= done and tags.get("eval_episodes") == wanted


def attack_overrides(cfg) -> list[str]:
    """The study's ``attack`` settings as ``attack.<key>=<value>`` recipe arguments."""
    out = []
    for key, value in attack_node(cfg).items():
        if value is None:
            out.append(f"attack.{key}=null")
        elif isinstance(value, (list, tuple)):
            out.append(f"attack.{key}=[{','.join(map(str, value))}]")
        else:
            out.append(f"attack.{key}={value}")
    return out


def run_threads(cfg) -> int:
    """Each training or evaluation process's torch threads: ``torch_threads``, ``auto``
    being this machine's cores shared by the ``jobs`` processes at once (at least 1)."""
    return resolve_torch_threads(cfg.torch_threads, cfg.jobs, minimum=1)


def job_python() -> str:
    """The executable a job's recipe runs with: ``$MMDDPG_JOB_PYTHON``, else this interpreter."""
    return os.environ.get(JOB_PYTHON) or sys.executable


def command(job: Job, cfg, uri: str, parent: str, bundle: Path | None = None,
            out_dir: Path | None = None) -> list[str]:
    """The recipe call of ``job``; ``out_dir``: an evaluation's own output directory (two
    evaluations started in the same second would share Hydra's time-stamped one, and each
    would log the other's tables)."""
    python = job_python()
    common = [f"mlflow.tracking_uri={uri}", f"mlflow.experiment={cfg.mlflow.experiment}"]
    if job.action == "evaluate" and job.in_bundle:
        return [python, str(RECIPES / "bundle.py"), "action=attack",
                f"bundle={Path(bundle).resolve()}", f"envs=[{job.env}]", f"algos=[{job.algo}]",
                f"seeds=[{job.seed}]", f"torch_threads={run_threads(cfg)}",
                *attack_overrides(cfg)]
    if job.action == "evaluate":
        protocols = job.protocols or wanted_protocols(cfg)
        args = [f"run_id={job.run_id}", "progress=false", f"protocols=[{','.join(protocols)}]",
                f"torch_threads={run_threads(cfg)}", *common]
        if cfg.eval_episodes:
            args.append(f"episodes={cfg.eval_episodes}")
        if "attack" in protocols:
            args += attack_overrides(cfg)
        if out_dir is not None:
            args.append(f"output_dir={out_dir}")
        return [python, str(RECIPES / "evaluate.py"), *args]
    if job.action == "resume":
        resume = (f"resume=[{','.join(job.checkpoints)}]" if len(job.checkpoints) > 1
                  else f"resume={job.checkpoint}")
        return [python, str(RECIPES / "train.py"), resume,
                "progress=log", f"torch_threads={run_threads(cfg)}"]
    seed = (f"seeds=[{','.join(map(str, job.seeds))}]" if len(job.seeds) > 1
            else f"seed={job.seed}")
    args = [f"env={job.env}", f"algo={job.algo}", seed,
            f"total_steps={cfg.total_steps}", "evaluate_at_end=true", "progress=log",
            f"torch_threads={run_threads(cfg)}", f"+mlflow.tags.study={cfg.name}",
            f"mlflow.parent_run_id={parent}", *common]
    if cfg.eval_episodes:
        args.append(f"eval_episodes={cfg.eval_episodes}")
    return [python, str(RECIPES / "train.py"), *args, *cfg.train_overrides]


def run_study(cfg, log_dir: Path) -> list[Job]:
    """Bring the study to completion; returns the plan it started from."""
    validate_study(cfg)
    uri = tracking_uri(cfg.mlflow.tracking_uri)
    exp_id = ensure_experiment(uri, cfg.mlflow.experiment)
    client = MlflowClient(tracking_uri=uri)
    bundle = resolve_bundle(cfg)
    jobs = plan(client, exp_id, cfg, bundled(bundle, cfg))
    todo = [j for j in jobs if j.action != "done"]
    if cfg.get("seeds_together", True):
        todo = together(todo, cfg.get("batch_seeds"))
    counts = {a: sum(j.action == a for j in jobs) for a in ("done", "evaluate", "resume", "train")}
    from_bundle = sum(j.in_bundle and j.action == "done" for j in jobs)
    print(f"study {cfg.name!r}: {len(jobs)} runs — " +
          ", ".join(f"{n} {a}" for a, n in counts.items()) +
          (f" ({from_bundle} of the done in bundle {bundle})" if bundle else ""), flush=True)
    if cfg.dry_run:
        for j in todo:
            what = (f" ({','.join(j.protocols)}{', in the bundle' if j.in_bundle else ''})"
                    if j.action == "evaluate" and j.protocols else "")
            print(f"  would {j.action}: {j.name}{what}")
        return jobs  # a dry run opens no parent run: nothing is left RUNNING
    parent = study_parent(client, exp_id, cfg.name)
    # RUNNING while this invocation works, FINISHED (or FAILED, with why) when it ends
    retry(client.update_run, parent, status="RUNNING")
    try:
        _run_jobs(_Invocation(cfg=cfg, log_dir=log_dir, client=client, exp_id=exp_id, uri=uri,
                              parent=parent, bundle=bundle, todo=todo), jobs)
    except BaseException as exc:
        lines = str(exc).strip().splitlines()
        retry(client.set_tag, parent, "failure",
              f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__)
        retry(client.set_terminated, parent, "KILLED" if isinstance(exc, KeyboardInterrupt)
              else "FAILED")
        raise
    retry(client.set_terminated, parent, "FINISHED")
    return jobs


def _run_jobs(run: "_Invocation", jobs: list[Job]) -> None:
    """Export what the store holds done and the bundle lacks, then run ``run.todo``,
    ``run.cfg.jobs`` at a time; raise, naming them, if any failed."""
    for env, algo in sorted({(j.env, j.algo) for j in jobs
                             if j.action == "done" and not j.in_bundle}):
        run.export(env, algo)  # finished before this bundle existed (or before bundles)
    if not run.todo:
        return
    run.log_dir.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max_workers=run.cfg.jobs) as pool:
        list(pool.map(run.execute, enumerate(run.todo)))
    if run.failures:
        raise RuntimeError(f"{len(run.failures)} study jobs failed: "
                           + ", ".join(j.name for j in run.failures) + f"; logs in {run.log_dir}")


@dataclass
class _Invocation:
    """What this invocation's jobs share: the study, its store and parent run, its bundle,
    where the logs go, the jobs to run and those that failed."""

    cfg: object
    log_dir: Path
    client: MlflowClient
    exp_id: str
    uri: str
    parent: str
    bundle: Path | None
    todo: list[Job]
    failures: list[Job] = field(default_factory=list)
    # one study-side store write or export at a time: jobs run in threads
    store_lock: threading.Lock = field(default_factory=threading.Lock)

    def execute(self, item: tuple[int, Job]) -> None:
        """One job to its end, its new runs attacked when the study attacks and its batch
        exported; a failure noted in ``failures``, not raised (the other jobs go on)."""
        i, job = item
        log = self.log_dir / (job.name.replace("/", "-") + ".log")
        start = time.time()
        print(f"[{i + 1}/{len(self.todo)}] {job.action} {job.name} (log: {log})", flush=True)
        rc = self.call(job, log)
        if rc == 0 and job.action in ("train", "resume") and after_training(self.cfg):
            rc = self.evaluate_new(job, log, i)
        status = "ok" if rc == 0 else f"FAILED (exit {rc})"
        print(f"[{i + 1}/{len(self.todo)}] {job.name}: {status} in {time.time() - start:.0f}s",
              flush=True)
        if rc != 0:
            self.failures.append(job)
            return
        try:
            self.export(job.env, job.algo)
        except Exception as exc:  # the runs are safe in the store; rerun to export them
            print(f"[{i + 1}/{len(self.todo)}] {job.name}: export to {self.bundle} FAILED: "
                  f"{exc}", flush=True)
            self.failures.append(job)

    def call(self, job: Job, log: Path) -> int:
        """The job's recipe run to its end, its output appended to ``log``; its exit code."""
        out_dir = (self.log_dir / "eval" / job.name.replace("/", "-")).resolve()
        with open(log, "a") as out:
            rc = subprocess.call(command(job, self.cfg, self.uri, self.parent, self.bundle,
                                         out_dir),
                                 stdout=out, stderr=subprocess.STDOUT, cwd=PROJECT_ROOT)
        if rc == 0 and job.action == "evaluate" and "attack" in job.protocols \
                and not job.in_bundle:  # a bundled run's attack tags itself
            with self.store_lock:
                _tag_attack(self.client, job.run_id, self.cfg, job.env)
        return rc

    def evaluate_new(self, job: Job, log: Path, i: int) -> int:
        """The runs a train or resume job just finished, evaluated on what training's own
        evaluation does not play (mass × friction, the attack) as the study asks."""
        piece = OmegaConf.merge(self.cfg, {"envs": [job.env], "algos": [job.algo],
                                           "only_seeds": list(job.seeds or (job.seed,))})
        with self.store_lock:
            follow = [j for j in plan(self.client, self.exp_id, piece)
                      if j.action == "evaluate"]
        for j in follow:
            print(f"[{i + 1}/{len(self.todo)}] evaluate {j.name} ({','.join(j.protocols)})",
                  flush=True)
            rc = self.call(j, log)
            if rc != 0:
                return rc
        return 0

    def export(self, env: str, algo: str) -> None:
        """That batch's done runs into the bundle (one export at a time: two jobs may finish
        together and the manifest is rebuilt by each export)."""
        if self.bundle is None:
            return
        piece = OmegaConf.merge(self.cfg, {"envs": [env], "algos": [algo]})
        with self.store_lock:
            done = [j.run_id for j in plan(self.client, self.exp_id, piece)
                    if j.action == "done"]
            if not done:
                return
            res = export_study(self.bundle, study=self.cfg.name, tracking_uri=self.uri,
                               experiment=self.cfg.mlflow.experiment, envs=[env],
                               algos=[algo], run_ids=done)
            print(f"exported {env}/{algo} to {self.bundle}: {len(res.exported)} new, "
                  f"{len(res.unchanged)} unchanged", flush=True)


def _tag_attack(client: MlflowClient, run_id: str, cfg, env: str) -> None:
    """Say at which settings the study attacked the run, with which results (alone: the
    evaluate recipe attacks one policy, a batch of one)."""
    data = retry(client.get_run, run_id).data
    retry(client.set_tag, run_id, ATTACK_TAG, attack_tag(attack_node(cfg), env, data.metrics))
    retry(client.set_tag, run_id, ATTACKED_TOGETHER_TAG, data.tags.get("seed", ""))
