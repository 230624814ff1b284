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

Nothing read from a bundle executes code: JSON, parquet, and ``torch.load(weights_only=True)``;
and nothing in it is trusted: every reader goes through :mod:`mmddpg_rl.bundle_format`
(the layout decides env, algo and seed; no links followed; sizes, keys, columns, types and
finite numbers checked). No machine's paths are published: a run's store, checkpoint
directory and resume paths are left out of ``run.json`` (``public_info``).

This module syncs bundles with MLflow and acts on them; the format lies below it:
:mod:`mmddpg_rl.bundle_format` reads a bundle's files and :mod:`mmddpg_rl.bundle_write`
writes them (layout, manifest, ``run.json``, whole run directories). The names callers
import from here (``read_manifest``, ``write_manifest``, ``run_dir``, ...) still are.
"""

from __future__ import annotations

import errno
import io
import json
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import torch
from mlflow.entities import Metric, Param
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from . import report
from .algorithms import REGISTRY, get_algorithm, user_actor_for
from .bundle_format import (ACTOR, CALIBRATION, FORMAT, MANIFEST, METRICS, RUN_FILE,
                            BadBundle, BundledRun, find_run, open_run, read_json,
                            is_str_map, read_manifest, read_runs, read_table, scan_runs)
from .bundle_write import (LAYOUT, METRIC_PARQUET, PARQUET, PRIVATE_KEYS, atomic_parquet,
                           atomic_write, bundle_lock, check_study, default_bundle_dir,
                           disk_error, public_info, rewritten, run_dir, sweep_temporaries,
                           write_manifest, write_run_info)
from .checkpoint import _short_of_space
from .tracking import tracking_uri as default_tracking_uri
from .envs import make_env, task_spec
from .errors import ConfigError, bad_value
from .evaluation import PROTOCOLS, calibration_costs
from .evaluation.attack import CONDITIONS, AttackResult, add_family, check_same_nominal
from .evaluation.attack_family import WORST, family_conditions, with_worst
from .files import remove, swap_in, temporary_name
from .progress import Progress
from .provenance import dirty_fields, environment, git_commit, git_state, public_command
from .run_evaluation import (attack_results, attack_settings, forget_attack_results,
                             resolve_policy, write_attack)
from .run_tags import (ATTACK_TAG, ATTACKED_TOGETHER_TAG, attack_current, attack_node,
                       attack_stamp, attack_tag, bundled_attack_metrics)
from .tracking import _PARAMS_PER_CALL, ensure_experiment, retry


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


def _recorded_versions(tags: dict) -> dict | None:
    """The run's tag ``versions`` (``provenance.version_tags``) as the map ``run.json``
    keeps, checked as the bundle reader checks it; None where the run recorded none."""
    try:
        v = json.loads(tags.get("versions") or "null")
    except ValueError:
        return None
    return v if v and is_str_map(v) else None


def _user_actor_state(uri: str, run_id: str) -> tuple[dict, dict]:
    """The trained user actor's state dict and its checkpoint's config and counters, from
    the run's final (else latest complete) checkpoint artifact, as evaluation finds it."""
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
    if not os.path.lexists(path / RUN_FILE):
        return False
    try:
        have = read_json(path / RUN_FILE)
        if not isinstance(have, dict) or not isinstance(have.get("tags"), dict):
            return False
    except BadBundle:  # damaged or planted: exported again, replaced
        return False
    tags = run.data.tags
    summary, old = _eval_summary(run), have.get("eval_summary") or {}
    if not (have.get("run_id") == run.info.run_id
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
    check_study(root, study)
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
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise disk_error(exc, root, "nothing was exported") from None
    sweep_temporaries(root)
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
    """Write one run's directory under a temporary name, then swap it in; a write that fails
    (disk full) removes the temporary directory and leaves the bundled copy as it was."""
    tmp = temporary_name(dst)
    try:
        _write_run(client, run, found, row, dst, tmp)
    except BaseException as exc:  # torch.save says "unexpected pos" for ENOSPC
        full = _short_of_space(dst.parent)
        remove(tmp)  # whatever stopped it: no half-written run
        if not isinstance(exc, (OSError, RuntimeError, ConfigError)) or (
                not isinstance(exc, OSError) and not full):
            raise
        if full:
            exc = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))
        kept = (f"{dst} is as it was" if dst.exists() else f"{dst} was not created")
        raise disk_error(exc, tmp, kept + "; the runs exported before it are kept (export "
                          "again to finish)") from None


def _write_run(client: MlflowClient, run, found: report.Study, row, dst: Path,
               tmp: Path) -> None:
    remove(tmp)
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
    stamp = attack_stamp(run.data.metrics)
    for stem in report.ATTACK_FILES:
        art = arts.get(f"eval/{stem}.csv")
        if art is not None:
            src = report.fetch(client, run.info.run_id, art, found.cache_dir, stamp)
            report.read_table(src).to_parquet(tmp / f"{stem}.parquet", **PARQUET)
    _metric_history(client, run).to_parquet(tmp / METRICS, **METRIC_PARQUET)
    info = {
        "env": row["env"], "algo": row["algo"], "seed": int(row["seed"]),
        "run_id": run.info.run_id, "experiment": found.experiment,
        "status": run.info.status, "start_time": run.info.start_time,
        "end_time": run.info.end_time, "run_name": run.info.run_name,
        "commit": commit, "commit_source": source,
        # the install that trained it, where the run recorded it (provenance.version_tags)
        **({"versions": v} if (v := _recorded_versions(tags)) else {}),
        "tags": tags, "params": params, "eval_summary": _eval_summary(run), **meta,
        "exported_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        # versions and CPU of the exporting process (the training's own, where the run
        # recorded them, are ``versions`` above) and its command, without paths
        "exported_with": {**environment(), "command": public_command()},
    }
    write_run_info(tmp, info)
    write_calibration(tmp)
    swap_in(tmp, dst)


# =========================================================================== read
def load_bundle(bundle: str | Path, *, envs: Sequence[str] | None = None,
                algos: Sequence[str] | None = None,
                metric: str = report.CURVE_METRIC) -> report.Study:
    """The bundle as a ``report.Study``: the same runs, tables and curves that
    ``report.load_study`` reads from the store the bundle was exported from. Every file is
    read through ``bundle_format`` (checked before use)."""
    root = Path(bundle)
    manifest = read_manifest(root)
    every = scan_runs(root)
    runs = [r for r in every if (envs is None or r.env in envs)
            and (algos is None or r.algo in algos)]
    if not runs:
        raise bad_value("bundle", str(bundle), f"a bundle with runs of envs={envs} "
                        f"algos={algos} (it has {len(every)} runs)")
    rows, tables, curves, episode_files, attack = [], {}, [], {}, []
    for run in runs:
        r, d = run.info, run.path
        run_id = r["run_id"]
        if run.has("attack.parquet"):
            attack.append(report.attack_run_table(run.table("attack.parquet"),
                                                  r["env"], r["algo"], r["seed"], run_id))
        for protocol in PROTOCOLS:
            if run.has(f"{protocol}.parquet"):
                raw = run.table(f"{protocol}.parquet")
                tables.setdefault((r["env"], protocol), []).append(
                    report.run_table(r["env"], protocol, raw, run_id, r["algo"], r["seed"]))
            if run.has(f"{protocol}_episodes.parquet"):  # read (and checked) when used
                episode_files[(run_id, protocol)] = d / f"{protocol}_episodes.parquet"
        rows.append({"env": r["env"], "algo": r["algo"], "seed": r["seed"], "run_id": run_id,
                     "start_time": r["start_time"], "study": r["tags"].get("study"),
                     "source_run_id": run_id})
        m = run.table(METRICS)
        m = m[m["key"] == metric]
        curves.append(report.curve_frame(r["env"], r["algo"], r["seed"], run_id,
                                         m["step"].tolist(), m["value"].tolist()))
    return report.assemble_study(
        name=manifest["study"], tracking_uri=f"bundle:{root}",
        experiment=runs[0].info["experiment"],
        rows=rows, tables=tables, curves=curves, metric=metric, cache_dir=root,
        episode_files=episode_files, source=f"bundle `{root}`", attack=attack)


def load_user_actor(bundle: str | Path, env: str, algo: str, seed: int):
    """``(user_actor, run_info)``: a published policy rebuilt from its stored config and
    filled from tensors only, ready for ``mmddpg_rl.evaluation.evaluate``."""
    return _actor_in(find_run(Path(bundle), env, algo, int(seed)))


def run_table(bundle: str | Path, env: str, algo: str, seed: int, name: str) -> pd.DataFrame:
    """One table (``metrics.parquet``, ``calibration_episodes.parquet``, ...) of one bundled
    run, read and checked (``bundle_format``): for readers outside this module."""
    return find_run(Path(bundle), env, algo, int(seed)).table(name)


def checked_table(path: str | Path, env: str) -> pd.DataFrame:
    """A bundled run's parquet table at ``path`` (a run directory ``scan_runs`` found),
    read without following a link and checked (``bundle_format.read_table``)."""
    return read_table(path, env)


def _actor_in(run: BundledRun):
    """``(user_actor, run_info)`` of the bundled run ``run``."""
    info = run.info
    where = run.path / RUN_FILE
    cfg = info["config"]
    names = ((cfg.get("env") or {}).get("name"), (cfg.get("algo") or {}).get("name"))
    if names != (run.env, run.algo):
        raise BadBundle(f"{where} refused: its config trains env={names[0]!r} "
                        f"algo={names[1]!r}, its directory runs/{run.name}")
    if run.algo not in REGISTRY:
        raise BadBundle(f"{where} refused: algo {run.algo!r} is not one of {sorted(REGISTRY)}")
    data = run.actor_bytes()
    cfg = OmegaConf.create(cfg)
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # a damaged or non-tensor file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BadBundle(f"{run.path / ACTOR} refused: not a file of tensors ({first})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor)
                                              for v in state.values()):
        raise BadBundle(f"{run.path / ACTOR} refused: not a state dict of tensors")
    spec_env = make_env(cfg.env.name, adversary_force=get_algorithm(cfg.algo.name).uses_force,
                        init_tracker=False, body=cfg.env.get("body"),
                        arm_joints=cfg.env.get("arm_joints"))
    actor = user_actor_for(spec_env, cfg.algo)
    spec_env.close()
    try:
        actor.load_state_dict(state)
    except RuntimeError as exc:
        raise BadBundle(f"{run.path / ACTOR} refused: not this run's user actor "
                        f"({str(exc).strip().splitlines()[0]})") from None
    actor.eval()
    return actor, info


def write_calibration(run: BundledRun | Path) -> pd.DataFrame:
    """The run's user actor on SPEC §6's reference episodes, written to its
    ``calibration_episodes.parquet`` (a fraction of a second per run); ``run``: a bundled
    run, or a run directory export is writing."""
    if isinstance(run, Path):
        run = _written_run(run)
    actor, info = _actor_in(run)
    costs = calibration_costs(actor, info["env"], physics_threads=1)
    atomic_parquet(costs, run.path / CALIBRATION)
    return costs


def _written_run(d: Path) -> BundledRun:
    """The run directory export is writing (under a temporary name), read back checked."""
    info = read_json(d / RUN_FILE)
    return open_run(d, info["env"], info["algo"], info["seed"])


def calibrate_bundle(bundle: str | Path, *, envs: Sequence[str] | None = None,
                     algos: Sequence[str] | None = None,
                     seeds: Sequence[int] | None = None) -> list[str]:
    """SPEC §6's reference episodes for the selected runs of ``bundle`` (``write_calibration``
    each), for a bundle exported before export wrote them; returns the runs' names."""
    root = Path(bundle)
    study = read_manifest(root)["study"]
    runs = _selected(root, envs, algos, seeds)
    for r in runs:
        write_calibration(r)
    write_manifest(root, study)
    return [r.name for r in runs]


def _selected(root: Path, envs, algos, seeds) -> list[BundledRun]:
    """The bundle's runs of ``envs`` × ``algos`` × ``seeds`` (``None``: all); a clear error
    when none is."""
    every = scan_runs(root)
    runs = [r for r in every if (envs is None or r.env in envs)
            and (algos is None or r.algo in algos)
            and (seeds is None or r.seed in seeds)]
    if not runs:
        raise bad_value("bundle", str(root), f"a bundle with runs of envs={envs} "
                        f"algos={algos} seeds={seeds} (it has {len(every)} runs)")
    return runs


# =========================================================================== import
def import_experiment(study: str) -> str:
    """The experiment a bundle of ``study`` is imported into by default: its own, so the
    runs of a bundle from elsewhere never mix with the store's own study."""
    return f"bundle-{study}"


#: MLflow's entities per ``log_batch`` call (its limits: 1000 in all, 100 params)
_BATCH = 1000


def _in_store(client: MlflowClient, ids: set[str]) -> tuple[set[str], list]:
    """Of the bundle's run ids ``ids``: those the store holds already (as an imported run's
    ``source_run_id``, in any experiment, or as the run itself: the store the bundle was
    exported from), and the FAILED imports of them a new import replaces."""
    exps = [e.experiment_id for e in retry_call(client.search_experiments)]
    have, failed = set(), []
    if not exps:
        return have, failed
    for r in report.search_runs(client, exps, "tags.source_run_id != ''"):
        if r.data.tags["source_run_id"] not in ids:
            continue
        if r.info.status == "FAILED":
            failed.append(r)
        else:
            have.add(r.data.tags["source_run_id"])
    listed = sorted(ids - have)
    for i in range(0, len(listed), 100):
        quoted = ",".join(f"'{x}'" for x in listed[i:i + 100])  # ids checked: [A-Za-z0-9_-]
        for r in report.search_runs(client, exps, f"attributes.run_id IN ({quoted})"):
            have.add(r.info.run_id)
    return have, failed


def retry_call(fn, *args, **kwargs):
    return retry(fn, *args, **kwargs)


@dataclass
class _Prepared:
    """One run's import, read and checked before anything is written to the store."""

    run: BundledRun
    metrics: pd.DataFrame  # key, step, timestamp, value (checked)
    tables: dict  # artifact name (eval/<stem>.csv) -> CSV text


def _prepare(run: BundledRun) -> _Prepared:
    run.actor_bytes()  # a plain file of bounded size (it is logged as an artifact)
    metrics = run.table(METRICS)[["key", "step", "timestamp", "value"]]
    tables = {}
    for name in sorted(run.files):
        if name.endswith(".parquet") and name != METRICS:
            tables[f"{name[:-len('.parquet')]}.csv"] = run.table(name).to_csv(index=False)
    return _Prepared(run, metrics, tables)


def import_bundle(bundle: str | Path, *, tracking_uri: str | None = None,
                  experiment: str | None = None,
                  progress: bool = False) -> dict[str, list[str]]:
    """Create the bundle's runs in an MLflow store, in the experiment ``experiment`` (None:
    ``import_experiment(study)``, the bundle's own), nested under a parent run of this
    import (tags ``study``, ``bundle_import=true``), FINISHED at the end.

    Each run gets its params, tags (plus ``source_run_id``, the id it had where it was
    trained), every metric history, its status and times, and as artifacts the evaluation
    tables as the training run stored them (``eval/<protocol>.csv``,
    ``eval/<protocol>_episodes.csv``, and ``eval/attack*.csv`` for an attacked run),
    ``bundle/run.json`` and ``bundle/user_actor.pt``.

    Atomic per run: every file of a run is read and checked before its MLflow run is
    created; a store write that fails marks the run FAILED with a ``failure`` tag, and a
    later import replaces it. A run the store already holds (an imported run with its id as
    ``source_run_id``, in any experiment, or the run itself: the store it was exported
    from) is skipped, so importing twice, or a grown bundle, adds only what is new. Returns
    ``{"imported": [...], "skipped": [...]}`` of ``env/algo/seedN`` names.
    """
    root = Path(bundle)
    manifest = read_manifest(root)
    study = manifest["study"]
    runs = scan_runs(root)
    uri = default_tracking_uri(tracking_uri)
    experiment = experiment or import_experiment(study)
    exp_id = ensure_experiment(uri, experiment)
    client = MlflowClient(tracking_uri=uri)
    have, failed = _in_store(client, {r.info["run_id"] for r in runs})
    out = {"imported": [], "skipped": []}
    todo = []
    for run in runs:
        (out["skipped"] if run.info["run_id"] in have else todo).append(run)
    out["skipped"] = [r.name for r in out["skipped"]]
    if not todo:
        return out
    for run in todo:  # every file of every run checked before anything is written
        run.check_tables()
        run.actor_bytes()
    for r in failed:  # a failed earlier import of a run about to be imported again
        retry(client.delete_run, r.info.run_id)
    parent = retry(client.create_run, exp_id, run_name=f"import {root.name}",
                   tags={"study": study, "bundle_import": "true",
                         "imported_from": str(root), "runs": str(len(todo))}).info.run_id
    bar = Progress(len(todo), mode="auto" if progress else "none", desc="import")
    try:
        for i, run in enumerate(todo):
            _import_run(client, exp_id, parent, root, _prepare(run), retry, _PARAMS_PER_CALL)
            out["imported"].append(run.name)
            bar.update(1)
            bar.report(i + 1, {})
    except BaseException as exc:
        retry(client.set_tag, parent, "failure", _one_line(exc))
        retry(client.set_terminated, parent, "FAILED")
        raise
    finally:
        bar.close()
    retry(client.set_terminated, parent, "FINISHED")
    return out


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _log_history(client: MlflowClient, run_id: str, metrics: list) -> None:
    """Every metric point of the new run ``run_id``, as ``log_batch`` would write them.

    ``log_batch`` writes at most 1000 points per call through the ORM, about 0.3 s per
    1000 on a shared 2-core machine: the paper's 742,100 points would take minutes. Into a
    SQL store, the points go in one bulk insert into MLflow's own ``metrics`` and
    ``latest_metrics`` tables (its table models, the latest point per key chosen by
    MLflow's rule: the greatest (step, timestamp, value)), ten times faster; the histories
    and latest values read back equal ``log_batch``'s (tests/test_hardening_bundle.py).
    Other stores (a tracking server) get ``log_batch``."""
    store = getattr(getattr(client, "_tracking_client", None), "store", None)
    try:
        from mlflow.store.tracking.dbmodels.models import SqlLatestMetric, SqlMetric
        from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore
    except ImportError:  # another MLflow layout: the public call
        store = None
    if store is None or not isinstance(store, SqlAlchemyStore):
        points = [Metric(k, float(v), int(t), int(s))
                  for k, s, t, v in metrics.itertuples(index=False)]
        for i in range(0, len(points), _BATCH):
            client.log_batch(run_id, metrics=points[i:i + _BATCH])
        return
    # log_batch drops exact duplicates too; values are finite (checked by bundle_format)
    frame = metrics.drop_duplicates().assign(is_nan=False, run_uuid=run_id)
    latest = frame.sort_values(["key", "step", "timestamp", "value"], kind="stable") \
        .groupby("key", sort=False).tail(1)

    def records(f: pd.DataFrame) -> list[dict]:  # Python scalars, as the driver binds them
        return [{"key": str(k), "step": int(s), "timestamp": int(t), "value": float(v),
                 "is_nan": False, "run_uuid": run_id}
                for k, s, t, v in f[["key", "step", "timestamp", "value"]].itertuples(
                    index=False)]

    with store.ManagedSessionMaker() as session:
        if len(frame):
            session.execute(SqlMetric.__table__.insert(), records(frame))
            session.execute(SqlLatestMetric.__table__.insert(), records(latest))


def _import_run(client: MlflowClient, exp_id: str, parent: str, root: Path, prep: _Prepared,
                retry, params_per_call: int) -> None:
    r = prep.run.info
    tags = {k: v for k, v in r["tags"].items() if k != "mlflow.parentRunId"}
    tags.update({"mlflow.parentRunId": parent, "source_run_id": r["run_id"],
                 "imported_from": str(root)})
    run = retry(client.create_run, exp_id, start_time=r["start_time"],
                run_name=r.get("run_name"), tags=tags)
    rid = run.info.run_id
    try:
        params = [Param(k, v) for k, v in r["params"].items()]
        for i in range(0, len(params), params_per_call):
            retry(client.log_batch, rid, params=params[i:i + params_per_call])
        retry(_log_history, client, rid, prep.metrics)
        with tempfile.TemporaryDirectory() as tmp:
            ev = Path(tmp) / "eval"
            ev.mkdir()
            for name, text in prep.tables.items():
                (ev / name).write_text(text)
            files = Path(tmp) / "bundle"
            files.mkdir()
            # copies of the checked bytes, never the bundle's paths (no link followed)
            (files / RUN_FILE).write_bytes(
                json.dumps(r, indent=1, sort_keys=True).encode() + b"\n")
            (files / ACTOR).write_bytes(prep.run.actor_bytes())
            retry(client.log_artifacts, rid, str(ev), "eval")
            retry(client.log_artifacts, rid, str(files), "bundle")
        retry(client.set_terminated, rid, r["status"], r.get("end_time"))
    except BaseException as exc:
        retry(client.set_tag, rid, "failure", f"import of {prep.run.name} failed: "
              f"{_one_line(exc)}; a later import replaces this run")
        retry(client.set_terminated, rid, "FAILED")
        if isinstance(exc, OSError):
            raise disk_error(exc, Path(exc.filename or root), f"run {prep.run.name} is "
                              "FAILED in the store (a later import replaces it); the runs "
                              "imported before it are kept") from None
        raise


# =========================================================================== attack
@dataclass(frozen=True)
class _Commit:
    """The code an action on a bundle runs (``provenance.git_state``), for the ``run.json``
    entry that says what was done to a run, when and by which commit."""

    head: str | None
    changed: tuple[str, ...] = ()  # the tracked files that differed from head

    @classmethod
    def now(cls) -> "_Commit":
        return cls(*git_state())

    def stamp(self, **more) -> dict:
        return {**more, "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "commit": self.head or "unknown", **dirty_fields(self.changed)}


def attack_bundle(bundle: str | Path, *, attack: dict | None = None,
                  envs: Sequence[str] | None = None, algos: Sequence[str] | None = None,
                  seeds: Sequence[int] | None = None,
                  progress: bool = False) -> dict[str, list[str]]:
    """The attack protocol on bundled policies, written into the bundle: for a study
    continued on a machine whose store does not hold the runs (their checkpoints are not in
    the bundle, only the user actors).

    ``attack`` is ``recipes/evaluate.py``'s ``attack`` node (missing keys: its defaults).
    Each selected run that is not yet attacked at these settings (``run_tags.attack_current``)
    gets its attack tables, ``eval/attack/...`` metrics (in ``metrics.parquet`` and its
    ``eval_summary``) and the tags an attack evaluation in the store would give it
    (``eval_protocols`` with ``attack``, ``eval_attack``), as a store run attacked by the
    study would be exported. Returns ``{"attacked": [...], "current": [...]}`` of
    ``env/algo/seedN`` names.
    """
    root = Path(bundle)
    study = read_manifest(root)["study"]
    attack = dict(attack or {})
    bounds, settings = attack_settings(attack, 0)  # a bad setting fails before any work
    runs = _selected(root, envs, algos, seeds)
    commit = _Commit.now()
    out = {"attacked": [], "current": []}
    pending: dict[tuple[str, str], list[BundledRun]] = {}
    for run in runs:  # scan_runs: env, algo, seed order
        r = run.info
        if attack_current(r["tags"], bundled_attack_metrics(r), attack, r["env"]):
            out["current"].append(run.name)
        else:
            pending.setdefault((run.env, run.algo), []).append(run)
    sweep_temporaries(root)
    for (env, algo), group in pending.items():
        # an (env, algo)'s seeds attacked as one batch, in seed order (issue 16's speed)
        for run in group:
            run.table(METRICS)  # checked before the attack's minutes, not after
        loaded = [_actor_in(run) for run in group]
        results = attack_results([actor for actor, _ in loaded], env, bounds, settings,
                                 progress=progress)
        together = ",".join(str(r.seed) for r in group)
        for k, (run, (_, info)) in enumerate(zip(group, loaded)):
            seed = run.seed
            # run.path comes from the layout: inside the bundle, no link on the way
            with rewritten(run.path) as tmp:
                _write_run_attack(tmp, run, info, results, k, attack, together, commit)
            out["attacked"].append(f"{env}/{algo}/seed{seed}")
        forget_attack_results([actor for actor, _ in loaded], env, bounds, settings)
    write_manifest(root, study)
    return out


def _write_run_attack(tmp: Path, run: BundledRun, info: dict, results, k: int, attack,
                      together: str, commit: _Commit) -> None:
    """One run's part of ``attack_bundle`` (policy ``k`` of ``results``), written into its
    directory's copy ``tmp``: the attack tables, the metrics, tags and ``run.json``."""
    metrics = _attack_tables(tmp, run, results, k, report.ATTACK_FILES)
    now = int(time.time() * 1000)
    step = int(info["counters"]["step"])
    m = run.table(METRICS)
    m = pd.concat([m, pd.DataFrame({"key": list(metrics), "step": step,
                                    "timestamp": now, "value": list(metrics.values())})],
                  ignore_index=True)
    m = m.sort_values(["key", "step", "timestamp"], kind="stable").reset_index(drop=True)
    m.to_parquet(tmp / METRICS, **METRIC_PARQUET)
    tags = info["tags"]
    tags["eval_protocols"] = ",".join(sorted(_paper_protocols(tags) | {"attack"}))
    tags["evaluated"] = "true"
    tags[ATTACK_TAG] = attack_tag(attack, run.env, metrics)
    tags[ATTACKED_TOGETHER_TAG] = together
    info["eval_summary"] = {**(info.get("eval_summary") or {}), "attack": metrics}
    info["attacked_in_bundle"] = commit.stamp()
    write_run_info(tmp, info)


def attack_family_bundle(bundle: str | Path, *, envs: Sequence[str] | None = None,
                         algos: Sequence[str] | None = None,
                         progress: bool = False) -> dict[str, list[str]]:
    """The worst case (docs/attack.md) for bundled runs already attacked: each (env, algo)'s
    attacked runs, in the order they were attacked together (``attacked_together``), play
    the task's family of state-feedback attackers on the attack's own episodes at its
    bounds, from the published user actors (evaluation only: no attacker is trained, the
    trained attacker's rows are kept as published). Their ``attack.parquet`` and
    ``attack_episodes.parquet`` get the family's conditions and the ``worst`` one, their
    ``metrics.parquet``, ``eval_summary`` and ``eval_attack`` tag the new ``eval/attack/...``
    entries; ``attack_training.parquet`` is untouched. The nominal costs are played again
    and must equal the published ones. Returns ``{"updated": [...], "skipped": [...]}``."""
    root = Path(bundle)
    study = read_manifest(root)["study"]
    runs = _selected(root, envs, algos, None)
    commit = _Commit.now()
    attacked = [run for run in runs if "attack.parquet" in run.files]
    out = {"updated": [], "skipped": [run.name for run in runs
                                      if "attack.parquet" not in run.files]}
    batches = _attacked_batches(attacked)  # a batch not whole is refused before any work
    sweep_temporaries(root)
    for env, algo, together, group in batches:
        loaded = [_actor_in(run) for run in group]
        episodes = pd.concat([run.table("attack_episodes.parquet").assign(policy=k)
                              for k, run in enumerate(group)], ignore_index=True)
        episodes = episodes[episodes["condition"].isin(CONDITIONS)]
        results = []
        for bound in sorted(episodes["bound"].unique()):
            t0 = time.time()
            base = AttackResult(env, float(bound), episodes[episodes["bound"] == bound]
                                .drop(columns=["bound"]).reset_index(drop=True),
                                pd.DataFrame(columns=["instance", "policy"]))
            results.append(add_family(base, [a for a, _ in loaded]))
            if progress:
                print(f"family {env}/{algo} seeds {together} bound {bound:g} N: "
                      f"{time.time() - t0:.0f} s", flush=True)
        for k, (run, (_, info)) in enumerate(zip(group, loaded)):
            _write_family(run, info, results, k, commit)
            out["updated"].append(run.name)
    write_manifest(root, study)
    return out


def _attacked_batches(runs: Sequence[BundledRun]
                      ) -> list[tuple[str, str, str, list[BundledRun]]]:
    """Attacked ``runs`` as the batches they were attacked in: ``(env, algo, together,
    runs)`` in ``attacked_together``'s seed order (an attack instance's randomness depends
    on its batch, so a batch is played again whole). A batch with a seed not among ``runs``
    is refused in one line."""
    by_seed: dict[tuple[str, str], dict[int, BundledRun]] = {}
    for run in runs:
        by_seed.setdefault((run.env, run.algo), {})[run.seed] = run
    out = []
    for (env, algo), found in by_seed.items():
        batches: dict[str, list[int]] = {}
        for seed, run in found.items():
            together = run.info["tags"].get(ATTACKED_TOGETHER_TAG) or str(seed)
            batches.setdefault(together, [int(x) for x in together.split(",")])
        for together, seeds in batches.items():
            absent = [x for x in seeds if x not in found]
            if absent:
                raise bad_value(f"runs/{env}/{algo}", f"seeds {sorted(found)}",
                                f"every seed attacked together with them ({together}; "
                                f"lacking {absent}): the batch is played again as attacked")
            out.append((env, algo, together, [found[x] for x in seeds]))
    return out


def attack_seeds_bundle(bundle: str | Path, *, env: str, bound: float,
                        attacker_seeds: Sequence[int], algos: Sequence[str] | None = None,
                        progress: bool = False) -> dict[str, list[str]]:
    """More trained-attacker seeds at one bound for bundled runs already attacked (issue 32,
    docs/attack.md, "Budget and seeds"): each (env, algo)'s attacked runs, as the batch they
    were attacked in, are attacked again at ``bound`` by attackers of the new
    ``attacker_seeds``, at every other setting the run's ``eval_attack`` tag says (the
    published budget). Their ``attacker`` rows join the published ones, so that bound's
    trained attacker is the mean over all its seeds and the worst case the strongest of
    them and the family; every published row keeps its values and the base conditions'
    rows their numbers; the new attackers' training curves join ``attack_training``. The
    nominal costs are played again and must equal the published ones. ``run.json`` records
    the seeds added (``seeds_in_bundle``); the tag's settings stay the study's. Returns
    ``{"updated": [...], "skipped": [...]}`` (skipped: not attacked, or not at ``bound``)."""
    root = Path(bundle)
    study = read_manifest(root)["study"]
    new = [int(x) for x in attacker_seeds]
    if not new or len(set(new)) != len(new):
        raise bad_value("attacker_seeds", list(attacker_seeds), "a non-empty list of "
                        "distinct seeds")
    out: dict[str, list[str]] = {"updated": [], "skipped": []}
    attacked = []
    for run in _selected(root, [env], algos, None):
        e = run.table("attack_episodes.parquet") if "attack.parquet" in run.files else None
        if e is None or not (e["bound"] == bound).any():
            out["skipped"].append(run.name)
            continue
        have = sorted(set(e.loc[(e["bound"] == bound) & (e["condition"] == "attacker"),
                                "attacker_seed"].astype(int)))
        if set(have) & set(new):
            raise bad_value("attacker_seeds", new, f"seeds {run.name} was not attacked with "
                            f"at {bound:g} N (it has {have})")
        attacked.append(run)
    batches = _attacked_batches(attacked)  # a batch not whole is refused before any work
    sweep_temporaries(root)
    commit = _Commit.now()
    for _, algo, _, group in batches:
        node = attack_node(group[0].info["tags"].get(ATTACK_TAG))
        node.pop("bounds")
        _, settings = attack_settings({**node, "attacker_seeds": new}, 0)
        loaded = [_actor_in(run) for run in group]
        actors = [actor for actor, _ in loaded]
        fresh = attack_results(actors, env, [bound], settings, progress=progress)[0]
        for k, (run, (_, info)) in enumerate(zip(group, loaded)):
            results = _with_seeds(run, fresh, k, bound, len(group))
            _write_family(run, info, results, 0, commit, stems=report.ATTACK_FILES,
                          record=("seeds_in_bundle", {"bound": float(bound),
                                                      "attacker_seeds": new}))
            out["updated"].append(run.name)
        forget_attack_results(actors, env, [bound], settings)
    write_manifest(root, study)
    return out


def _with_seeds(run: BundledRun, fresh: AttackResult, k: int, bound: float, P: int
                ) -> list[AttackResult]:
    """Run ``run``'s attack (policy ``k`` of a batch of ``P``) per bound, as one policy's
    ``AttackResult``: at ``bound`` with ``fresh``'s attacker rows and training curves (its
    instances numbered after the published ones) added and the worst case taken again."""
    episodes = run.table("attack_episodes.parquet")
    training = run.table("attack_training.parquet")
    task = task_spec(run.env)
    mine = fresh.episodes[fresh.episodes["policy"] == k].drop(columns=["policy", "worst_of"])
    nominal = episodes[(episodes["bound"] == bound) & (episodes["condition"] == "nominal")]
    check_same_nominal(mine.loc[mine["condition"] == "nominal", "cost"], nominal["cost"],
                       run.name, f"<attack of {run.env} at {bound:g} N>")
    results = []
    for b in sorted(episodes["bound"].unique()):
        e = episodes[(episodes["bound"] == b) & (episodes["condition"] != WORST)]
        t = training[training["bound"] == b]
        if b == bound:
            had = e.loc[e["condition"] == "attacker", "attacker_seed"].nunique()
            base = e["condition"].isin(CONDITIONS).to_numpy()
            e = pd.concat([e[base], mine[mine["condition"] == "attacker"].assign(bound=b),
                           e[~base]], ignore_index=True)
            curve = fresh.train_curve[fresh.train_curve["policy"] == k]
            # the batch's instances were P x had; the new ones are numbered after them
            curve = curve.assign(instance=curve["instance"] + P * had)
            t = pd.concat([t, curve.drop(columns="policy").assign(bound=b)], ignore_index=True)
        e = with_worst(e.drop(columns=["bound", "worst_of"]).assign(policy=0),
                       family_conditions(task))
        results.append(AttackResult(run.env, float(b), e,
                                    t.drop(columns="bound").assign(policy=0)))
    return results


def published_rows_first(episodes: pd.DataFrame) -> pd.DataFrame:
    """An attack's episodes with the trained attack's conditions (nominal, random, attacker)
    first, in their order, then the family's and the worst case's: the rows a bundle
    published before the family keep their row numbers (``replay`` and its tests address
    rows by number)."""
    base = episodes["condition"].isin(CONDITIONS).to_numpy()
    return pd.concat([episodes[base], episodes[~base]], ignore_index=True)


def _write_family(run: BundledRun, info: dict, results, k: int, commit: _Commit,
                  stems: Sequence[str] = ("attack", "attack_episodes"),
                  record: tuple[str, dict] = ("family_in_bundle", {})) -> None:
    """One run's part of ``attack_family_bundle`` (and ``attack_seeds_bundle``): policy
    ``k``'s attack tables ``stems`` of ``results`` and its metrics, swapped in as a whole
    directory (a kill leaves the old one or the new one); ``record``: the ``run.json`` key
    that says what was done, and what else it records."""
    with rewritten(run.path) as tmp:
        metrics = _attack_tables(tmp, run, results, k, stems, reorder=published_rows_first)
        _family_metrics_and_tags(tmp, run, info, metrics, commit.stamp(**record[1]),
                                 record[0])


def _family_metrics_and_tags(tmp: Path, run: BundledRun, info: dict, metrics: dict,
                             stamp: dict, key: str) -> None:
    """The family's metrics (a value as published keeps its row), the attack tag's results
    stamp and ``run.json`` with ``stamp`` under ``key``, written into the run directory's
    copy ``tmp``."""
    m = run.table(METRICS)
    last = (m[m["key"].isin(list(metrics))].sort_values(["step", "timestamp"])
            .groupby("key")["value"].last())
    changed = [key for key, v in metrics.items() if key not in last or last[key] != v]
    if changed:  # an entry whose value is as published keeps its published row
        now = int(time.time() * 1000)
        step = int(info["counters"]["step"])
        m = m[~m["key"].isin(changed)]
        m = pd.concat([m, pd.DataFrame({"key": changed, "step": step, "timestamp": now,
                                        "value": [metrics[x] for x in changed]})],
                      ignore_index=True)
        m = m.sort_values(["key", "step", "timestamp"], kind="stable").reset_index(drop=True)
        m.to_parquet(tmp / METRICS, **METRIC_PARQUET)
    tags = info["tags"]
    old = tags.get(ATTACK_TAG) or ""
    tags[ATTACK_TAG] = old.rsplit("; results ", 1)[0] + "; results " + attack_stamp(metrics)
    info["eval_summary"] = {**(info.get("eval_summary") or {}), "attack": metrics}
    info[key] = stamp
    write_run_info(tmp, info)


def _attack_tables(tmp: Path, run: BundledRun, results, k: int, stems: Sequence[str],
                   reorder=None) -> dict:
    """Policy ``k``'s attack tables of ``results`` (``run``'s) into ``tmp`` as parquet
    (through CSV, as a store run's files are; ``reorder`` applied to the episodes); its
    attack metrics."""
    with tempfile.TemporaryDirectory() as ev:
        _, metrics = write_attack(results, k, run.env, out_dir=Path(ev),
                                  label=f"{run.algo} seed {run.seed}")
        for stem in stems:
            frame = report.read_table(Path(ev) / f"{stem}.csv")
            if reorder is not None and stem == "attack_episodes":
                frame = reorder(frame)
            frame.to_parquet(tmp / f"{stem}.parquet", **PARQUET)
    return report.attack_metrics(metrics)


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
                           experiment=cfg.mlflow.experiment or report.DEFAULT_EXPERIMENT,
                           envs=cfg.envs, algos=cfg.algos, cache_dir=cfg.cache_dir)
        notes = "".join(f"\nnote: {n}" for n in res.notes)
        return (f"bundle {res.bundle}: {len(res.exported)} runs exported, "
                f"{len(res.unchanged)} unchanged, {len(read_runs(res.bundle))} in all{notes}")
    if cfg.action == "import":
        root = _given_bundle(cfg, "import")
        start = time.time()
        res = import_bundle(root, tracking_uri=cfg.mlflow.tracking_uri,
                            experiment=cfg.mlflow.experiment, progress=True)
        exp = cfg.mlflow.experiment or import_experiment(read_manifest(root)["study"])
        return (f"bundle {root}: {len(res['imported'])} runs imported into experiment "
                f"{exp!r} of {default_tracking_uri(cfg.mlflow.tracking_uri)} in "
                f"{time.time() - start:.0f} s, {len(res['skipped'])} already there")
    if cfg.action == "attack":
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
    if cfg.action == "scrub":
        root = _given_bundle(cfg, "scrub")
        changed = scrub_bundle(root)
        return (f"bundle {root}: machine paths removed from {len(changed)} run.json files "
                f"({', '.join(PRIVATE_KEYS)}, exported_from)")
    raise bad_value("action", cfg.action, "export, import, attack, calibrate or scrub")


def scrub_bundle(bundle: str | Path) -> list[str]:
    """Rewrite each ``run.json`` of ``bundle`` without the machine paths older exports wrote
    (``public_info``), under ``bundle_lock``; every other value, and so every number, is
    kept (the JSON is written as export writes it). Versions an old run did not record are
    not made up: they stay absent. Returns the runs rewritten."""
    root = Path(bundle)
    read_manifest(root)
    changed = []
    with bundle_lock(root):
        for run in scan_runs(root):
            path = run.path / RUN_FILE
            old = read_json(path)
            new = public_info(old)
            if new != old:
                atomic_write(path, json.dumps(new, indent=1, sort_keys=True) + "\n")
                changed.append(run.name)
    return changed


__all__ = ["ACTOR", "BadBundle", "CALIBRATION", "ExportResult", "FORMAT",
           "LAYOUT", "MANIFEST", "METRICS", "PRIVATE_KEYS", "RUN_FILE", "attack_bundle",
           "attack_family_bundle", "attack_seeds_bundle", "bundle_lock", "calibrate_bundle",
           "checked_table",
           "default_bundle_dir", "export_study", "import_bundle", "import_experiment",
           "load_bundle", "load_user_actor", "public_info", "read_manifest", "read_runs",
           "run_bundle_command", "run_dir", "run_table",
           "scrub_bundle", "sweep_temporaries", "write_calibration", "write_manifest"]
