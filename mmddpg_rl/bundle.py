"""A study's results as plain files: exported from MLflow, read back, imported into MLflow.

A *bundle* (``results/<study>/``, layout in ``docs/bundle.md``) holds, per finished,
evaluated training run, everything the report, the claims and a later evaluation need:
its config, params, tags and code commit (``run.json``), both protocols' per-configuration
tables and per-episode costs, every metric history (learning curve, adversary diagnostics,
``eval/*`` summaries) and the final user actor's weights (tensors only); for a run evaluated
on the attack protocol too, its attack tables (per bound and condition, per episode, the
attackers' training curves); ``attack_bundle`` attacks bundled runs in place.
``manifest.json`` lists the runs; it is rebuilt from the run directories after every export, so subsets
exported separately (other envs, other algorithms, other machines) merge into one bundle.

Nothing read from a bundle executes code: JSON, parquet, and ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import pandas as pd
import torch
from mlflow.entities import Metric, Param, RunTag
from mlflow.tracking import MlflowClient

from . import report
from .config import PROJECT_ROOT, AttackProtocolConfig
from .config import tracking_uri as default_tracking_uri
from .errors import bad_value
from .evaluation import PROTOCOLS
from .provenance import git_commit

FORMAT = "mmddpg_rl.bundle"
VERSION = 1
MANIFEST = "manifest.json"
RUN_FILE = "run.json"
METRICS = "metrics.parquet"
ACTOR = "user_actor.pt"
CALIBRATION = "calibration_episodes.parquet"
#: parquet, zstd: float64 kept exactly, about half the size of gzipped CSV
PARQUET = {"compression": "zstd", "index": False}
#: metric histories: steps and timestamps delta-encoded (a third smaller than plain)
METRIC_PARQUET = {**PARQUET, "use_dictionary": ["key"],
                  "column_encoding": {"step": "DELTA_BINARY_PACKED",
                                      "timestamp": "DELTA_BINARY_PACKED"}}

LAYOUT = {
    MANIFEST: "format, version, study, this layout, one entry per run",
    "runs/<env>/<algo>/seed<seed>/" + RUN_FILE: (
        "run_id, experiment, status, start/end time (ms), tags, params, commit and where it "
        "came from, the resolved training config, the training counters, exported_at"),
    "runs/<env>/<algo>/seed<seed>/<protocol>.parquet": (
        "the run's eval/<protocol>.csv: one row per configuration (configuration columns, "
        "mean_cost, std_cost, episodes)"),
    "runs/<env>/<algo>/seed<seed>/<protocol>_episodes.parquet": (
        "the run's eval/<protocol>_episodes.csv: one row per evaluation episode"),
    "runs/<env>/<algo>/seed<seed>/" + METRICS: (
        "every metric history of the run: key, step, timestamp (ms), value"),
    "runs/<env>/<algo>/seed<seed>/" + ACTOR: (
        "the final user actor's state dict (tensors only; torch.load(weights_only=True))"),
    "runs/<env>/<algo>/seed<seed>/" + CALIBRATION: (
        "the final user actor on SPEC §6's reference episodes (nominal, no force, reset "
        "seeds 10000 + i, the episodes of SB3 DDPG's numbers): episode, reset_seed, "
        "discounted_cost"),
    "runs/<env>/<algo>/seed<seed>/attack.parquet": (
        "only for a run evaluated on the attack protocol: its eval/attack.csv, one row per "
        "bound and condition (nominal, random, attacker): mean, std, std_attacker_seeds, rise"),
    "runs/<env>/<algo>/seed<seed>/attack_episodes.parquet": (
        "with attack.parquet: eval/attack_episodes.csv, one row per evaluation episode"),
    "runs/<env>/<algo>/seed<seed>/attack_training.parquet": (
        "with attack.parquet: eval/attack_training.csv, each attacker's training episodes"),
}


def default_bundle_dir(study: str) -> Path:
    return PROJECT_ROOT / "results" / study


def run_dir(bundle: Path, env: str, algo: str, seed: int) -> Path:
    return Path(bundle) / "runs" / env / algo / f"seed{int(seed)}"


# =========================================================================== manifest
def read_runs(bundle: str | Path) -> list[dict]:
    """Every bundled run's ``run.json`` (env, algo, seed order)."""
    root = Path(bundle) / "runs"
    runs = [json.loads(p.read_text()) for p in sorted(root.glob(f"*/*/seed*/{RUN_FILE}"))]
    return sorted(runs, key=lambda r: (r["env"], r["algo"], r["seed"]))


def read_manifest(bundle: str | Path) -> dict:
    """``manifest.json`` of ``bundle``; a clear error if it is not a bundle of this format."""
    path = Path(bundle) / MANIFEST
    if not path.exists():
        raise bad_value("bundle", str(bundle), f"a results bundle directory (no {MANIFEST} in it)")
    manifest = json.loads(path.read_text())
    if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise bad_value("bundle", str(bundle), f"a bundle of format {FORMAT!r} version {VERSION} "
                        f"(its manifest says {manifest.get('format')!r} "
                        f"{manifest.get('version')!r})")
    return manifest


def write_manifest(bundle: Path, study: str) -> dict:
    """Rebuild ``manifest.json`` from the run directories (no timestamps: a re-export that
    changes nothing leaves it byte-identical). Under a lock on the bundle directory (no
    lock file to commit): two study processes exporting their batches at once must not
    write back a stale list."""
    import fcntl

    fd = os.open(bundle, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        return _write_manifest(Path(bundle), study)
    finally:
        os.close(fd)  # releases the lock


def _manifest_entry(bundle: Path, r: dict) -> dict:
    from .study import ATTACK_TAG

    entry = {"env": r["env"], "algo": r["algo"], "seed": r["seed"], "run_id": r["run_id"],
             "path": run_dir(Path("."), r["env"], r["algo"], r["seed"]).as_posix(),
             "commit": r["commit"], "total_steps": r["params"].get("total_steps"),
             "eval_episodes": r["tags"].get("eval_episodes")}
    d = run_dir(bundle, r["env"], r["algo"], r["seed"])
    files = [f"{stem}.parquet" for stem in report.ATTACK_FILES
             if (d / f"{stem}.parquet").exists()]
    if files:  # only then: a bundle without attack results keeps its manifest
        entry["attack"] = {"files": files, "settings": r["tags"].get(ATTACK_TAG)}
    if (d / CALIBRATION).exists():
        entry["calibration"] = CALIBRATION
    return entry


def _write_manifest(bundle: Path, study: str) -> dict:
    runs = read_runs(bundle)
    manifest = {
        "format": FORMAT, "version": VERSION, "study": study, "layout": LAYOUT,
        "lower_is_better": "every cost is a discounted cost (sum of 0.99^k c): lower is better",
        "runs": [_manifest_entry(bundle, r) for r in runs],
    }
    _atomic_write(bundle / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    return manifest


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _check_study(bundle: Path, study: str) -> None:
    if (bundle / MANIFEST).exists():
        have = read_manifest(bundle)["study"]
        if have != study:
            raise bad_value("study", study, f"the study of bundle {bundle}, {have!r} "
                            "(one bundle holds one study)")


# =========================================================================== export
def _commit(tags: dict, params: dict) -> tuple[str, str]:
    """The code's commit: recorded by the run if it was, else the exporting checkout's."""
    for key in ("git_commit", "mlflow.source.git.commit"):
        if tags.get(key):
            return tags[key], f"tag {key}"
        if params.get(key):
            return params[key], f"param {key}"
    head, dirty = git_commit()
    if head is None:
        return "unknown", "the run recorded none and the exporting checkout is not a git repo"
    return head, ("the run recorded none: HEAD of the exporting checkout"
                  + (" (with uncommitted changes)" if dirty else ""))


def _user_actor_state(uri: str, run_id: str) -> tuple[dict, dict]:
    """The trained user actor's state dict and its checkpoint's config and counters, from
    the run's final (else latest complete) checkpoint artifact, as evaluation finds it."""
    from .run_evaluation import resolve_policy

    actor, meta = resolve_policy(run_id=run_id, uri=uri)
    state = {k: v.detach().clone().contiguous() for k, v in actor.state_dict().items()}
    return state, {"config": meta["config"], "counters": meta["counters"]}


def _metric_history(client: MlflowClient, run) -> pd.DataFrame:
    rows = []
    for key in sorted(run.data.metrics):
        for m in client.get_metric_history(run.info.run_id, key):
            rows.append((key, int(m.step), int(m.timestamp), float(m.value)))
    frame = pd.DataFrame(rows, columns=["key", "step", "timestamp", "value"])
    return frame.sort_values(["key", "step", "timestamp"], kind="stable").reset_index(drop=True)


def _paper_protocols(tags: dict) -> set[str]:
    return set((tags.get("eval_protocols") or "").split(",")) - {"attack", ""}


def _is_current(path: Path, run) -> bool:
    """The bundled copy is of this run and of its latest evaluation. A bundled attack that
    the store's run does not have (attacked in the bundle, ``attack_bundle``) is kept."""
    from .study import ATTACK_TAG

    if not (path / RUN_FILE).exists():
        return False
    have = json.loads((path / RUN_FILE).read_text())
    tags = run.data.tags
    summary, old = _eval_summary(run), have.get("eval_summary") or {}
    if not (have["run_id"] == run.info.run_id
            and _paper_protocols(have["tags"]) == _paper_protocols(tags)
            and have["tags"].get("eval_episodes") == tags.get("eval_episodes")
            and all(old.get(p) == summary.get(p) for p in PROTOCOLS)):
        return False
    if "attack" not in summary:
        return True
    return (old.get("attack") == summary["attack"]
            and have["tags"].get(ATTACK_TAG) == tags.get(ATTACK_TAG))


def _eval_summary(run) -> dict:
    """The run's ``eval/<protocol>/mean_cost`` metrics, and its ``eval/attack/...`` ones when
    it was attacked: they change when it is evaluated again."""
    out = {p: run.data.metrics.get(f"eval/{p}/mean_cost") for p in PROTOCOLS}
    attack = report.attack_metrics(run.data.metrics)
    if attack:  # absent otherwise: a run never attacked keeps the summary it always had
        out["attack"] = attack
    return out


@dataclass
class ExportResult:
    bundle: Path
    exported: list[str] = field(default_factory=list)  # "env/algo/seedN" written
    unchanged: list[str] = field(default_factory=list)  # already bundled, same run
    notes: list[str] = field(default_factory=list)


def export_study(bundle: str | Path | None = None, *, study: str,
                 tracking_uri: str | None = None, experiment: str = report.DEFAULT_EXPERIMENT,
                 envs: Sequence[str] | None = None, algos: Sequence[str] | None = None,
                 run_ids: Sequence[str] | None = None,
                 cache_dir: str | Path | None = None) -> ExportResult:
    """Export the finished, evaluated runs of ``study`` (those of ``envs`` × ``algos`` when
    given, and only ``run_ids`` when given) from the store into ``bundle`` (default
    ``results/<study>``).

    Idempotent and additive: a run already bundled with the same run id and evaluation is
    left as it is; other runs in the bundle are kept; the manifest is rebuilt from all of
    them. Runs are chosen as ``report.load_study`` chooses them (newest run of an
    (env, algo, seed) wins), so the bundle holds exactly what the report reads.
    """
    if not isinstance(study, str) or not study:
        raise bad_value("study", study, "a study name (the runs' study tag)")
    root = Path(bundle) if bundle is not None else default_bundle_dir(study)
    _check_study(root, study)
    found = report.load_study(tracking_uri, experiment=experiment, study=study,
                              cache_dir=cache_dir)
    runs = found.runs
    for key, values in (("envs", envs), ("algos", algos)):
        if values is not None:
            col = key[:-1]
            unknown = sorted(set(values) - set(runs[col]))
            if unknown:
                raise bad_value(key, list(values), f"names among the study's evaluated runs' "
                                f"{key}: {sorted(set(runs[col]))}")
            runs = runs[runs[col].isin(list(values))]
    if run_ids is not None:
        runs = runs[runs["run_id"].isin(list(run_ids))]
    client = MlflowClient(tracking_uri=found.tracking_uri)
    result = ExportResult(root, notes=list(found.notes))
    root.mkdir(parents=True, exist_ok=True)
    for _, row in runs.iterrows():
        run = client.get_run(row["run_id"])
        dst = run_dir(root, row["env"], row["algo"], row["seed"])
        name = f"{row['env']}/{row['algo']}/seed{row['seed']}"
        if _is_current(dst, run):
            result.unchanged.append(name)
            continue
        _export_run(client, run, found, row, dst)
        result.exported.append(name)
    write_manifest(root, study)
    return result


def _export_run(client: MlflowClient, run, found: report.Study, row, dst: Path) -> None:
    """Write one run's directory under a temporary name, then swap it in."""
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    tags, params = dict(run.data.tags), dict(run.data.params)
    commit, source = _commit(tags, params)
    state, meta = _user_actor_state(found.tracking_uri, run.info.run_id)
    torch.save(state, tmp / ACTOR)
    for protocol in PROTOCOLS:
        for suffix in ("", "_episodes"):
            src = found.cache_dir / run.info.run_id / "eval" / f"{protocol}{suffix}.csv"
            if src.exists():
                report.read_table(src).to_parquet(tmp / f"{protocol}{suffix}.parquet", **PARQUET)
    arts = {a.path: a for a in client.list_artifacts(run.info.run_id, "eval")}
    stamp = report.attack_stamp(run.data.metrics)
    for stem in report.ATTACK_FILES:
        art = arts.get(f"eval/{stem}.csv")
        if art is not None:
            src = report._fetch(client, run.info.run_id, art, found.cache_dir, stamp)
            report.read_table(src).to_parquet(tmp / f"{stem}.parquet", **PARQUET)
    _metric_history(client, run).to_parquet(tmp / METRICS, **METRIC_PARQUET)
    info = {
        "env": row["env"], "algo": row["algo"], "seed": int(row["seed"]),
        "run_id": run.info.run_id, "experiment": found.experiment,
        "status": run.info.status, "start_time": run.info.start_time,
        "end_time": run.info.end_time, "run_name": run.info.run_name,
        "commit": commit, "commit_source": source,
        "tags": tags, "params": params, "eval_summary": _eval_summary(run), **meta,
        "exported_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "exported_from": found.tracking_uri,
    }
    (tmp / RUN_FILE).write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
    write_calibration(tmp)
    old = dst.with_name(f".{dst.name}.{os.getpid()}.old")
    if dst.exists():
        os.replace(dst, old)
    os.replace(tmp, dst)
    shutil.rmtree(old, ignore_errors=True)


# =========================================================================== read
def load_bundle(bundle: str | Path, *, envs: Sequence[str] | None = None,
                algos: Sequence[str] | None = None,
                metric: str = report.CURVE_METRIC) -> report.Study:
    """The bundle as a ``report.Study``: the same runs, tables and curves that
    ``report.load_study`` reads from the store the bundle was exported from."""
    root = Path(bundle)
    manifest = read_manifest(root)
    runs = [r for r in read_runs(root) if (envs is None or r["env"] in envs)
            and (algos is None or r["algo"] in algos)]
    if not runs:
        raise bad_value("bundle", str(bundle), f"a bundle with runs of envs={envs} "
                        f"algos={algos} (it has {len(read_runs(root))} runs)")
    rows, tables, curves, episode_files, attack = [], {}, [], {}, []
    for r in runs:
        d = run_dir(root, r["env"], r["algo"], r["seed"])
        run_id = r["run_id"]
        if (d / "attack.parquet").exists():
            attack.append(report.attack_run_table(pd.read_parquet(d / "attack.parquet"),
                                                  r["env"], r["algo"], r["seed"], run_id))
        for protocol in PROTOCOLS:
            if (d / f"{protocol}.parquet").exists():
                raw = pd.read_parquet(d / f"{protocol}.parquet")
                tables.setdefault((r["env"], protocol), []).append(
                    report.run_table(r["env"], protocol, raw, run_id, r["algo"], r["seed"]))
            if (d / f"{protocol}_episodes.parquet").exists():
                episode_files[(run_id, protocol)] = d / f"{protocol}_episodes.parquet"
        rows.append({"env": r["env"], "algo": r["algo"], "seed": r["seed"], "run_id": run_id,
                     "start_time": r["start_time"], "study": r["tags"].get("study"),
                     "source_run_id": run_id})
        m = pd.read_parquet(d / METRICS)
        m = m[m["key"] == metric]
        curves.append(report.curve_frame(r["env"], r["algo"], r["seed"], run_id,
                                         m["step"].tolist(), m["value"].tolist()))
    return report.assemble_study(
        name=manifest["study"], tracking_uri=f"bundle:{root}", experiment=runs[0]["experiment"],
        rows=rows, tables=tables, curves=curves, metric=metric, cache_dir=root,
        episode_files=episode_files, source=f"bundle `{root}`", attack=attack)


def load_user_actor(bundle: str | Path, env: str, algo: str, seed: int):
    """``(user_actor, run_info)``: a published policy rebuilt from its stored config and
    filled from tensors only, ready for ``mmddpg_rl.evaluation.evaluate``."""
    d = run_dir(Path(bundle), env, algo, seed)
    if not (d / ACTOR).exists():
        have = [f"{r['env']}/{r['algo']}/seed{r['seed']}" for r in read_runs(bundle)]
        raise bad_value("run", f"{env}/{algo}/seed{seed}", f"a run of bundle {bundle}: {have}")
    return _actor_in(d)


def _actor_in(d: Path):
    """``(user_actor, run_info)`` of the run directory ``d``."""
    from omegaconf import OmegaConf

    from .algorithms import get_algorithm, user_actor_for
    from .envs import make_env

    info = json.loads((d / RUN_FILE).read_text())
    cfg = OmegaConf.create(info["config"])
    spec_env = make_env(cfg.env.name, adversary_force=get_algorithm(cfg.algo.name).uses_force,
                        init_tracker=False, body=cfg.env.get("body"),
                        arm_joints=cfg.env.get("arm_joints"))
    actor = user_actor_for(spec_env, cfg.algo)
    spec_env.close()
    actor.load_state_dict(torch.load(d / ACTOR, map_location="cpu", weights_only=True))
    actor.eval()
    return actor, info


def write_calibration(d: Path) -> pd.DataFrame:
    """The run directory ``d``'s user actor on SPEC §6's reference episodes, written to
    ``d/calibration_episodes.parquet`` (a fraction of a second per run)."""
    from .evaluation import calibration_costs

    actor, info = _actor_in(d)
    costs = calibration_costs(actor, info["env"], physics_threads=1)
    _atomic_parquet(costs, d / CALIBRATION)
    return costs


def _atomic_parquet(frame: pd.DataFrame, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    frame.to_parquet(tmp, **PARQUET)
    os.replace(tmp, path)


def calibrate_bundle(bundle: str | Path, *, envs: Sequence[str] | None = None,
                     algos: Sequence[str] | None = None,
                     seeds: Sequence[int] | None = None) -> list[str]:
    """SPEC §6's reference episodes for the selected runs of ``bundle`` (``write_calibration``
    each), for a bundle exported before export wrote them; returns the runs' names."""
    root = Path(bundle)
    study = read_manifest(root)["study"]
    runs = _selected(root, envs, algos, seeds)
    for r in runs:
        write_calibration(run_dir(root, r["env"], r["algo"], r["seed"]))
    write_manifest(root, study)
    return [f"{r['env']}/{r['algo']}/seed{r['seed']}" for r in runs]


def _selected(root: Path, envs, algos, seeds) -> list[dict]:
    """The bundle's runs of ``envs`` × ``algos`` × ``seeds`` (``None``: all); a clear error
    when none is."""
    every = read_runs(root)
    runs = [r for r in every if (envs is None or r["env"] in envs)
            and (algos is None or r["algo"] in algos)
            and (seeds is None or r["seed"] in seeds)]
    if not runs:
        raise bad_value("bundle", str(root), f"a bundle with runs of envs={envs} "
                        f"algos={algos} seeds={seeds} (it has {len(every)} runs)")
    return runs


# =========================================================================== import
def import_bundle(bundle: str | Path, *, tracking_uri: str | None = None,
                  experiment: str = report.DEFAULT_EXPERIMENT) -> dict[str, list[str]]:
    """Create the bundle's runs in an MLflow store, nested under the study's parent run.

    Each run gets its params, tags (plus ``source_run_id``, the id it had where it was
    trained), every metric history, its status and times, and as artifacts the evaluation
    tables as the training run stored them (``eval/<protocol>.csv``,
    ``eval/<protocol>_episodes.csv``, and ``eval/attack*.csv`` for an attacked run),
    ``bundle/run.json`` and ``bundle/user_actor.pt``. A
    run already imported (same ``source_run_id`` in the experiment) is skipped, so importing
    twice, or a grown bundle, adds only what is new. Returns ``{"imported": [...],
    "skipped": [...]}`` of ``env/algo/seedN`` names.
    """
    from .study import study_parent
    from .tracking import _PARAMS_PER_CALL, ensure_experiment, retry

    root = Path(bundle)
    manifest = read_manifest(root)
    uri = default_tracking_uri(tracking_uri)
    exp_id = ensure_experiment(uri, experiment)
    client = MlflowClient(tracking_uri=uri)
    parent = study_parent(client, exp_id, manifest["study"])
    have = {r.data.tags.get("source_run_id")
            for r in report.search_runs(client, exp_id, "tags.source_run_id != ''")}
    out = {"imported": [], "skipped": []}
    for r in read_runs(root):
        name = f"{r['env']}/{r['algo']}/seed{r['seed']}"
        if r["run_id"] in have:
            out["skipped"].append(name)
            continue
        tags = {k: v for k, v in r["tags"].items() if k != "mlflow.parentRunId"}
        tags.update({"mlflow.parentRunId": parent, "source_run_id": r["run_id"],
                     "imported_from": str(root)})
        run = retry(client.create_run, exp_id, start_time=r["start_time"],
                     run_name=r.get("run_name"), tags=tags)
        rid = run.info.run_id
        params = [Param(k, v) for k, v in r["params"].items()]
        for i in range(0, len(params), _PARAMS_PER_CALL):
            retry(client.log_batch, rid, params=params[i:i + _PARAMS_PER_CALL])
        d = run_dir(root, r["env"], r["algo"], r["seed"])
        m = pd.read_parquet(d / METRICS)
        metrics = [Metric(k, float(v), int(t), int(s))
                   for k, s, t, v in m[["key", "step", "timestamp", "value"]].itertuples(
                       index=False)]
        for i in range(0, len(metrics), 1000):
            retry(client.log_batch, rid, metrics=metrics[i:i + 1000])
        with tempfile.TemporaryDirectory() as tmp:
            ev = Path(tmp) / "eval"
            ev.mkdir()
            for f in sorted(d.glob("*.parquet")):
                if f.name != METRICS:
                    pd.read_parquet(f).to_csv(ev / f"{f.stem}.csv", index=False)
            retry(client.log_artifacts, rid, str(ev), "eval")
            for f in (RUN_FILE, ACTOR):
                retry(client.log_artifact, rid, str(d / f), "bundle")
        retry(client.set_terminated, rid, r["status"], r.get("end_time"))
        out["imported"].append(name)
    return out


# =========================================================================== attack
def attack_bundle(bundle: str | Path, *, attack: dict | None = None,
                  envs: Sequence[str] | None = None, algos: Sequence[str] | None = None,
                  seeds: Sequence[int] | None = None,
                  progress: bool = False) -> dict[str, list[str]]:
    """The attack protocol on bundled policies, written into the bundle: for a study
    continued on a machine whose store does not hold the runs (their checkpoints are not in
    the bundle, only the user actors).

    ``attack`` is ``recipes/evaluate.py``'s ``attack`` node (missing keys: its defaults).
    Each selected run that is not yet attacked at these settings (``study.attack_current``)
    gets its attack tables, ``eval/attack/...`` metrics (in ``metrics.parquet`` and its
    ``eval_summary``) and the tags an attack evaluation in the store would give it
    (``eval_protocols`` with ``attack``, ``eval_attack``), as a store run attacked by the
    study would be exported. Returns ``{"attacked": [...], "current": [...]}`` of
    ``env/algo/seedN`` names.
    """
    from .run_evaluation import (attack_results, attack_settings, forget_attack_results,
                                 write_attack)
    from .study import (ATTACK_TAG, ATTACKED_TOGETHER_TAG, attack_current, attack_tag,
                        bundled_attack_metrics)

    root = Path(bundle)
    study = read_manifest(root)["study"]
    attack = dict(attack or {})
    bounds, settings = attack_settings(attack, 0)  # a bad setting fails before any work
    runs = _selected(root, envs, algos, seeds)
    head, dirty = git_commit()
    out = {"attacked": [], "current": []}
    pending: dict[tuple[str, str], list[dict]] = {}
    for r in sorted(runs, key=lambda r: (r["env"], r["algo"], r["seed"])):
        if attack_current(r["tags"], bundled_attack_metrics(r), attack, r["env"]):
            out["current"].append(f"{r['env']}/{r['algo']}/seed{r['seed']}")
        else:
            pending.setdefault((r["env"], r["algo"]), []).append(r)
    for (env, algo), group in pending.items():
        # an (env, algo)'s seeds attacked as one batch, in seed order (issue 16's speed)
        loaded = [load_user_actor(root, env, algo, r["seed"]) for r in group]
        results = attack_results([actor for actor, _ in loaded], env, bounds, settings,
                                 progress=progress)
        together = ",".join(str(r["seed"]) for r in group)
        for k, (r, (_, info)) in enumerate(zip(group, loaded)):
            seed = r["seed"]
            dst = run_dir(root, env, algo, seed)
            tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.copytree(dst, tmp)
            with tempfile.TemporaryDirectory() as ev:
                _, metrics = write_attack(results, k, env, out_dir=Path(ev),
                                          label=f"{algo} seed {seed}")
                for stem in report.ATTACK_FILES:  # through CSV, as a store run's files are
                    report.read_table(Path(ev) / f"{stem}.csv").to_parquet(
                        tmp / f"{stem}.parquet", **PARQUET)
            metrics = report.attack_metrics(metrics)
            now = int(time.time() * 1000)
            step = int(info["counters"]["step"])
            m = pd.read_parquet(tmp / METRICS)
            m = pd.concat([m, pd.DataFrame({"key": list(metrics), "step": step,
                                            "timestamp": now, "value": list(metrics.values())})],
                          ignore_index=True)
            m = m.sort_values(["key", "step", "timestamp"], kind="stable").reset_index(drop=True)
            m.to_parquet(tmp / METRICS, **METRIC_PARQUET)
            tags = info["tags"]
            tags["eval_protocols"] = ",".join(sorted(_paper_protocols(tags) | {"attack"}))
            tags["evaluated"] = "true"
            tags[ATTACK_TAG] = attack_tag(attack, env, metrics)
            tags[ATTACKED_TOGETHER_TAG] = together
            info["eval_summary"] = {**(info.get("eval_summary") or {}), "attack": metrics}
            info["attacked_in_bundle"] = {
                "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "commit": head or "unknown", "dirty": bool(dirty)}
            (tmp / RUN_FILE).write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
            old = dst.with_name(f".{dst.name}.{os.getpid()}.old")
            os.replace(dst, old)
            os.replace(tmp, dst)
            shutil.rmtree(old, ignore_errors=True)
            out["attacked"].append(f"{env}/{algo}/seed{seed}")
        forget_attack_results([actor for actor, _ in loaded], env, bounds, settings)
    write_manifest(root, study)
    return out


# =========================================================================== config
@dataclass
class BundleMlflowConfig:
    tracking_uri: Optional[str] = None  # None: $MLFLOW_TRACKING_URI, else the project store
    experiment: str = report.DEFAULT_EXPERIMENT


@dataclass
class BundleConfig:
    # export (store -> bundle) | import (bundle -> store) | attack (the attack protocol on
    # bundled policies, written into the bundle) | calibrate (SPEC §6's reference episodes
    # of bundled policies, for a bundle exported before export wrote them)
    action: str = "export"
    study: Optional[str] = None  # export: the runs' study tag (required)
    bundle: Optional[str] = None  # None: results/<study> under the project root
    envs: Optional[list[str]] = None  # export only these envs (None: all)
    algos: Optional[list[str]] = None  # export only these algorithms (None: all)
    seeds: Optional[list[int]] = None  # attack / calibrate only these seeds (None: all)
    # attack: recipes/evaluate.py's attack node (docs/attack.md)
    attack: AttackProtocolConfig = field(default_factory=AttackProtocolConfig)
    cache_dir: Optional[str] = None  # downloaded eval CSVs (None: the report's user cache)
    mlflow: BundleMlflowConfig = field(default_factory=BundleMlflowConfig)


def register_bundle_config() -> None:
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="bundle_schema", node=BundleConfig)


def _given_bundle(cfg, action: str) -> Path:
    """The bundle ``recipes/bundle.py <action>`` works on: ``bundle=``, or ``study=<name>``'s."""
    if cfg.bundle is None and not cfg.study:
        raise bad_value("bundle", None, f"the bundle directory to {action} (or study=<name> "
                        "for results/<name>)")
    return Path(cfg.bundle) if cfg.bundle else default_bundle_dir(cfg.study)


def run_bundle_command(cfg) -> str:
    """What ``recipes/bundle.py`` does; returns the line to print."""
    if cfg.action == "export":
        if not cfg.study:
            raise bad_value("study", cfg.study, "the study to export (the runs' study tag)")
        res = export_study(cfg.bundle, study=cfg.study, tracking_uri=cfg.mlflow.tracking_uri,
                           experiment=cfg.mlflow.experiment, envs=cfg.envs, algos=cfg.algos,
                           cache_dir=cfg.cache_dir)
        notes = "".join(f"\nnote: {n}" for n in res.notes)
        return (f"bundle {res.bundle}: {len(res.exported)} runs exported, "
                f"{len(res.unchanged)} unchanged, {len(read_runs(res.bundle))} in all{notes}")
    if cfg.action == "import":
        root = _given_bundle(cfg, "import")
        res = import_bundle(root, tracking_uri=cfg.mlflow.tracking_uri,
                            experiment=cfg.mlflow.experiment)
        return (f"bundle {root}: {len(res['imported'])} runs imported into "
                f"{default_tracking_uri(cfg.mlflow.tracking_uri)}, "
                f"{len(res['skipped'])} already there")
    if cfg.action == "attack":
        from omegaconf import OmegaConf

        root = _given_bundle(cfg, "attack")
        res = attack_bundle(root, attack=OmegaConf.to_container(cfg.attack), envs=cfg.envs,
                            algos=cfg.algos, seeds=cfg.get("seeds"), progress=True)
        return (f"bundle {root}: {len(res['attacked'])} runs attacked, "
                f"{len(res['current'])} already attacked at these settings")
    if cfg.action == "calibrate":
        root = _given_bundle(cfg, "calibrate")
        done = calibrate_bundle(root, envs=cfg.envs, algos=cfg.algos, seeds=cfg.get("seeds"))
        return (f"bundle {root}: {len(done)} runs played on SPEC §6's reference episodes "
                f"({CALIBRATION})")
    raise bad_value("action", cfg.action, "export, import, attack or calibrate")


__all__ = ["BundleConfig", "ExportResult", "attack_bundle", "calibrate_bundle",
           "default_bundle_dir", "export_study", "import_bundle", "load_bundle",
           "load_user_actor", "read_manifest", "read_runs", "register_bundle_config",
           "run_bundle_command", "write_calibration", "write_manifest"]
