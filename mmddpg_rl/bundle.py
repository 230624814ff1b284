"""A study's results as plain files: exported from MLflow, read back, imported into MLflow.

A *bundle* (``results/<study>/``, layout in ``docs/bundle.md``) holds, per finished,
evaluated training run, everything the report, the claims and a later evaluation need:
its config, params, tags and code commit (``run.json``), both protocols' per-configuration
tables and per-episode costs, every metric history (learning curve, adversary diagnostics,
``eval/*`` summaries) and the final user actor's weights (tensors only). ``manifest.json``
lists the runs; it is rebuilt from the run directories after every export, so subsets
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
from .config import PROJECT_ROOT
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


def _write_manifest(bundle: Path, study: str) -> dict:
    runs = read_runs(bundle)
    manifest = {
        "format": FORMAT, "version": VERSION, "study": study, "layout": LAYOUT,
        "lower_is_better": "every cost is a discounted cost (sum of 0.99^k c): lower is better",
        "runs": [{"env": r["env"], "algo": r["algo"], "seed": r["seed"], "run_id": r["run_id"],
                  "path": run_dir(Path("."), r["env"], r["algo"], r["seed"]).as_posix(),
                  "commit": r["commit"], "total_steps": r["params"].get("total_steps"),
                  "eval_episodes": r["tags"].get("eval_episodes")} for r in runs],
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


def _is_current(path: Path, run) -> bool:
    """The bundled copy is of this run and of its latest evaluation."""
    if not (path / RUN_FILE).exists():
        return False
    have = json.loads((path / RUN_FILE).read_text())
    tags = run.data.tags
    return (have["run_id"] == run.info.run_id
            and all(have["tags"].get(k) == tags.get(k) for k in ("eval_protocols",
                                                                    "eval_episodes"))
            and have.get("eval_summary") == _eval_summary(run))


def _eval_summary(run) -> dict:
    """The run's ``eval/<protocol>/mean_cost`` metrics: they change when it is re-evaluated."""
    return {p: run.data.metrics.get(f"eval/{p}/mean_cost") for p in PROTOCOLS}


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
    rows, tables, curves, episode_files = [], {}, [], {}
    for r in runs:
        d = run_dir(root, r["env"], r["algo"], r["seed"])
        run_id = r["run_id"]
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
        episode_files=episode_files, source=f"bundle `{root}`")


def load_user_actor(bundle: str | Path, env: str, algo: str, seed: int):
    """``(user_actor, run_info)``: a published policy rebuilt from its stored config and
    filled from tensors only, ready for ``mmddpg_rl.evaluation.evaluate``."""
    from omegaconf import OmegaConf

    from .algorithms import get_algorithm, user_actor_for
    from .envs import make_env

    d = run_dir(Path(bundle), env, algo, seed)
    if not (d / ACTOR).exists():
        have = [f"{r['env']}/{r['algo']}/seed{r['seed']}" for r in read_runs(bundle)]
        raise bad_value("run", f"{env}/{algo}/seed{seed}", f"a run of bundle {bundle}: {have}")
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


# =========================================================================== import
def import_bundle(bundle: str | Path, *, tracking_uri: str | None = None,
                  experiment: str = report.DEFAULT_EXPERIMENT) -> dict[str, list[str]]:
    """Create the bundle's runs in an MLflow store, nested under the study's parent run.

    Each run gets its params, tags (plus ``source_run_id``, the id it had where it was
    trained), every metric history, its status and times, and as artifacts the evaluation
    tables as the training run stored them (``eval/<protocol>.csv``,
    ``eval/<protocol>_episodes.csv``), ``bundle/run.json`` and ``bundle/user_actor.pt``. A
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


# =========================================================================== config
@dataclass
class BundleMlflowConfig:
    tracking_uri: Optional[str] = None  # None: $MLFLOW_TRACKING_URI, else the project store
    experiment: str = report.DEFAULT_EXPERIMENT


@dataclass
class BundleConfig:
    action: str = "export"  # export (store -> bundle) | import (bundle -> store)
    study: Optional[str] = None  # export: the runs' study tag (required)
    bundle: Optional[str] = None  # None: results/<study> under the project root
    envs: Optional[list[str]] = None  # export only these envs (None: all)
    algos: Optional[list[str]] = None  # export only these algorithms (None: all)
    cache_dir: Optional[str] = None  # downloaded eval CSVs (None: the report's user cache)
    mlflow: BundleMlflowConfig = field(default_factory=BundleMlflowConfig)


def register_bundle_config() -> None:
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="bundle_schema", node=BundleConfig)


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
        if cfg.bundle is None and not cfg.study:
            raise bad_value("bundle", None, "the bundle directory to import (or study=<name> "
                            "for results/<name>)")
        root = Path(cfg.bundle) if cfg.bundle else default_bundle_dir(cfg.study)
        res = import_bundle(root, tracking_uri=cfg.mlflow.tracking_uri,
                            experiment=cfg.mlflow.experiment)
        return (f"bundle {root}: {len(res['imported'])} runs imported into "
                f"{default_tracking_uri(cfg.mlflow.tracking_uri)}, "
                f"{len(res['skipped'])} already there")
    raise bad_value("action", cfg.action, "export or import")


__all__ = ["BundleConfig", "ExportResult", "default_bundle_dir", "export_study",
           "import_bundle", "load_bundle", "load_user_actor", "read_manifest", "read_runs",
           "register_bundle_config", "run_bundle_command", "write_manifest"]
