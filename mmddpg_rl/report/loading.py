"""Reading a study back: finished, evaluated runs of a study from the MLflow store (or a
results bundle, through :func:`assemble_study`), their per-configuration tables and learning
curves, through a per-user checked cache."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd
from mlflow.tracking import MlflowClient

from ..bundle_format import read_table as read_bundled
from ..config import DEFAULT_EXPERIMENT
from ..envs import TASKS
from ..errors import ConfigError, bad_value
from ..evaluation import PROTOCOLS, config_columns, protocol_grid
from ..evaluation.attack import CONDITIONS, OUTPUT_TABLES
from ..evaluation.attack_family import WORST
from ..files import atomic_write_text, sha256, swap_in
from ..run_tags import attack_stamp
from ..tracking import tracking_uri as default_tracking_uri
from .common import ALGO_ORDER, CURVE_METRIC, ENV_ORDER, ordered, config_label


@dataclass
class Study:
    """The evaluated runs of one study, as read back from MLflow.

    Attributes:
        name: the ``study`` tag searched for (``None``: every evaluated run).
        tracking_uri, experiment: where they were found.
        runs: one row per run kept: ``env``, ``algo``, ``seed`` (int), ``run_id``,
            ``start_time`` (ms), ``study``.
        tables: ``(env, protocol) ->`` one row per (run, configuration): ``env``, ``algo``,
            ``seed``, ``run_id``, ``config`` (index in ``protocol_grid``), ``config_label``,
            the configuration columns, ``mean_cost``, ``std_cost`` (over episodes),
            ``episodes`` — exactly the run's ``eval/<protocol>.csv``.
        curves: the learning-curve history of every run: ``env``, ``algo``, ``seed``,
            ``run_id``, ``step`` (env steps), ``value`` (``metric``).
        metric: the learning-curve metric.
        cache_dir: where the artifacts were downloaded (``<cache_dir>/<run_id>/eval/...``).
        notes: runs that were left out and why (duplicates, missing tags or artifacts).
        episode_files: ``(run_id, protocol) ->`` the per-episode table (CSV or parquet);
            runs not in it are looked up under ``cache_dir``.
        source: where the runs were read, for ``results.md`` (empty: the store).
        attack: the attack protocol's tables of the runs that have one (``eval/attack.csv``):
            ``env``, ``algo``, ``seed``, ``run_id``, then one row per bound and condition
            (``ATTACK_COLUMNS``); empty when no run was attacked.
    """

    name: Optional[str]
    tracking_uri: str
    experiment: str
    runs: pd.DataFrame
    tables: dict[tuple[str, str], pd.DataFrame]
    curves: pd.DataFrame
    metric: str
    cache_dir: Path
    notes: list[str] = field(default_factory=list)
    episode_files: dict[tuple[str, str], Path] = field(default_factory=dict)
    source: str = ""
    attack: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=ATTACK_RUN_COLUMNS))

    @property
    def label(self) -> str:
        return self.name if self.name is not None else "all"

    @property
    def envs(self) -> list[str]:
        return ordered(self.runs["env"].unique(), ENV_ORDER)

    def algos(self, env: str) -> list[str]:
        return ordered(self.runs.loc[self.runs["env"] == env, "algo"].unique(), ALGO_ORDER)

    def protocols(self, env: str) -> list[str]:
        return [p for p in PROTOCOLS if (env, p) in self.tables]

    def per_seed(self, env: str, protocol: str, algo: str) -> list[pd.DataFrame]:
        """One ``evaluate``-like frame per seed (seed order), for ``across_seeds``."""
        t = self.tables.get((env, protocol))
        if t is None:
            return []
        cols = config_columns(env, protocol)
        out = []
        for _, g in t[t["algo"] == algo].groupby("seed", sort=True):
            f = g.sort_values("config")[cols + ["mean_cost", "std_cost", "episodes"]]
            f = f.reset_index(drop=True)
            f.attrs = {"config_columns": cols, "seed": int(g["seed"].iloc[0])}
            out.append(f)
        return out

    def episodes(self, env: str, protocol: str) -> pd.DataFrame:
        """Every cached ``eval/<protocol>_episodes.csv`` of ``env``'s runs, with run columns."""
        frames = []
        for _, r in self.runs[self.runs["env"] == env].iterrows():
            path = self.episode_files.get(
                (r["run_id"], protocol),
                self.cache_dir / r["run_id"] / "eval" / f"{protocol}_episodes.csv")
            if path.exists():
                if path.suffix == ".parquet":  # a bundle's: read as a stranger's file
                    f = read_bundled(path, env)
                else:
                    f = read_table(path)
                f.insert(0, "run_id", r["run_id"])
                f.insert(0, "seed", r["seed"])
                f.insert(0, "algo", r["algo"])
                frames.append(f)
        if not frames:
            return pd.DataFrame()
        return pd.concat(frames, ignore_index=True)


#: The attack protocol's files in a run's ``eval/`` (``run_evaluation.run_attack``), and
#: the columns of ``attack.csv`` (one row per bound and condition).
ATTACK_FILES = OUTPUT_TABLES
ATTACK_COLUMNS = ["bound", "condition", "mean", "std", "std_attacker_seeds", "rise"]
ATTACK_CONDITIONS = CONDITIONS
#: The worst case's condition, and what else a row may be: a member of the task's family of
#: state-feedback attackers (``attack_family``, docs/attack.md); ``worst_of`` names the
#: attacker a ``worst`` row's episodes are from (on every other row: its own condition).
ATTACK_WORST = WORST
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyz0123456789_")
ATTACK_RUN_COLUMNS = ["env", "algo", "seed", "run_id", *ATTACK_COLUMNS, "worst_of"]


def attack_run_table(raw: pd.DataFrame, env: str, algo: str, seed: int,
                     run_id: str) -> pd.DataFrame:
    """One run's ``eval/attack.csv`` as a row block of ``Study.attack``."""
    missing = [c for c in ATTACK_COLUMNS if c not in raw]
    if missing:
        raise ConfigError(f"run {run_id}: eval/attack.csv lacks columns {missing}")
    task = TASKS.get(env)  # a task of its own config (env=mujoco): its family is its own
    family = [m.name for m in task.family] if task is not None else None
    known = set(ATTACK_CONDITIONS) | {WORST}
    def unknown(c) -> bool:
        if family is not None:
            return c not in family
        return not (isinstance(c, str) and c and set(c) <= _NAME_CHARS)
    bad = sorted(c for c in set(raw["condition"]) - known if unknown(c))
    if bad:
        raise ConfigError(f"run {run_id}: eval/attack.csv has conditions {bad}, not "
                          f"{list(ATTACK_CONDITIONS)}, the task's family "
                          f"{family if family is not None else '(its own)'} or {WORST!r}")
    short = [f"{b:g}" for b, g in raw.groupby("bound") if g["condition"].duplicated().any()
             or not set(ATTACK_CONDITIONS) <= set(g["condition"])]
    if short:
        raise ConfigError(f"run {run_id}: eval/attack.csv lacks a condition at bounds {short} "
                          f"(each bound has one row per {list(ATTACK_CONDITIONS)}, then one "
                          "per family member and the worst case)")
    if (raw["condition"] == WORST).any():
        lacking = [f"{b:g}" for b, g in raw.groupby("bound") if not (g["condition"] == WORST).any()]
        if lacking:
            raise ConfigError(f"run {run_id}: eval/attack.csv has the worst case at some "
                              f"bounds but not at {lacking}")
    frame = raw[ATTACK_COLUMNS].copy()
    frame["worst_of"] = (raw["worst_of"].astype(str) if "worst_of" in raw
                         else raw["condition"].astype(str))
    for col, value in (("run_id", run_id), ("seed", seed), ("algo", algo), ("env", env)):
        frame.insert(0, col, value)
    return frame


def read_table(path: str | Path) -> pd.DataFrame:
    """An evaluation table, CSV (as MLflow holds it) or parquet (as a bundle holds it).

    CSV floats are parsed exactly (``round_trip``): pandas' default fast parser can be one
    ulp off, and a bundle must hold the very numbers the training run wrote."""
    path = Path(path)
    if path.suffix == ".parquet":
        return pd.read_parquet(path)
    return pd.read_csv(path, float_precision="round_trip")


def user_cache_root() -> Path:
    """This user's cache folder (``platformdirs`` when installed, else ``~/.cache``): never
    a shared temp dir, where another user could plant files the report would read."""
    try:
        import platformdirs

        return Path(platformdirs.user_cache_dir("mmddpg_rl"))
    except ImportError:
        return Path.home() / ".cache" / "mmddpg_rl"


def _default_cache_dir(uri: str) -> Path:
    key = hashlib.sha1(uri.encode()).hexdigest()[:12]
    return user_cache_root() / "report" / key


def fetch(client: MlflowClient, run_id: str, artifact, cache_dir: Path, stamp=None) -> Path:
    """The cached copy of one artifact file, downloaded again unless the cached copy is
    what the store holds now.

    The store tells only a file's size, so each download leaves a sidecar
    ``<file>.json`` with the size, the SHA-256 and ``stamp`` (the run's evaluation summary,
    which changes when the run is re-evaluated). A copy is used only if its size equals the
    store's, its bytes still hash to the sidecar's and the stamp is unchanged.
    """
    dst = cache_dir / run_id / artifact.path
    side = dst.with_name(dst.name + ".json")
    if dst.exists() and side.exists():
        try:
            meta = json.loads(side.read_text())
        except ValueError:
            meta = {}
        size = dst.stat().st_size
        if (meta.get("stamp") == stamp and meta.get("size") == size
                and (artifact.file_size is None or artifact.file_size == size)
                and meta.get("sha256") == sha256(dst)):
            return dst
    dst.parent.mkdir(parents=True, exist_ok=True)
    # no tqdm bar per file (MLflow reads this variable at each download); a user's own
    # setting wins
    var = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"
    ours = var not in os.environ
    if ours:
        os.environ[var] = "false"
    try:
        with tempfile.TemporaryDirectory(dir=dst.parent) as tmp:
            local = Path(client.download_artifacts(run_id, artifact.path, tmp))
            info = {"size": local.stat().st_size, "sha256": sha256(local), "stamp": stamp}
            swap_in(local, dst)  # atomic: concurrent readers never see half a file
        atomic_write_text(side, json.dumps(info))
    finally:
        if ours:
            os.environ.pop(var, None)
    return dst


def search_runs(client: MlflowClient, exp_id: str | list[str], filter_string: str) -> list:
    """Every run matching ``filter_string`` in the experiment ``exp_id`` (or each of a list),
    newest first (all pages)."""
    runs, token = [], None
    ids = list(exp_id) if isinstance(exp_id, (list, tuple)) else [exp_id]
    while True:
        page = client.search_runs(ids, filter_string, max_results=1000, page_token=token,
                                  order_by=["attributes.start_time DESC"])
        runs.extend(page)
        token = page.token
        if not token:
            return runs


def check_grid(env: str, protocol: str, frame: pd.DataFrame, run_id: str) -> pd.DataFrame:
    """Attach ``config``/``config_label``; refuse a table that is not the SPEC §4 grid."""
    cols = config_columns(env, protocol)
    grid = pd.DataFrame(protocol_grid(env, protocol))[cols]
    grid["config"] = np.arange(len(grid))
    missing = [c for c in cols + ["mean_cost"] if c not in frame]
    if missing:
        raise ConfigError(f"run {run_id}: eval/{protocol}.csv lacks columns {missing}")
    merged = frame.merge(grid, on=cols, how="left")
    if merged["config"].isna().any() or len(frame) != len(grid):
        raise ConfigError(
            f"run {run_id}: eval/{protocol}.csv has {len(frame)} rows that are not the "
            f"{len(grid)} configurations of the {env} {protocol} grid (SPEC §4)")
    merged["config"] = merged["config"].astype(int)
    merged["config_label"] = [config_label(env, protocol, r) for _, r in merged.iterrows()]
    return merged


def run_table(env: str, protocol: str, raw: pd.DataFrame, run_id: str, algo: str,
              seed: int) -> pd.DataFrame:
    """One run's ``eval/<protocol>.csv`` as a row block of ``Study.tables``."""
    frame = check_grid(env, protocol, raw, run_id)
    for col, value in (("run_id", run_id), ("seed", seed), ("algo", algo), ("env", env)):
        frame.insert(0, col, value)
    return frame


def curve_frame(env: str, algo: str, seed: int, run_id: str, steps, values) -> pd.DataFrame:
    return pd.DataFrame({"env": env, "algo": algo, "seed": seed, "run_id": run_id,
                         "step": steps, "value": values})


CURVE_COLUMNS = ["env", "algo", "seed", "run_id", "step", "value"]


def assemble_study(*, name, tracking_uri, experiment, rows, tables, curves, metric, cache_dir,
                   notes=(), episode_files=None, source="", attack=()) -> Study:
    """A ``Study`` from per-run pieces (shared by the store and the bundle readers);
    ``attack``: ``attack_run_table`` blocks."""
    curves = [c for c in curves if len(c)]
    attack = [a for a in attack if len(a)]
    return Study(
        name=name, tracking_uri=tracking_uri, experiment=experiment,
        runs=pd.DataFrame(rows),
        tables={k: pd.concat(v, ignore_index=True) for k, v in tables.items()},
        curves=(pd.concat(curves, ignore_index=True) if curves
                else pd.DataFrame(columns=CURVE_COLUMNS)),
        metric=metric, cache_dir=Path(cache_dir), notes=list(notes),
        episode_files=dict(episode_files or {}), source=source,
        attack=(pd.concat(attack, ignore_index=True).sort_values(
            ["env", "algo", "seed", "bound"], kind="stable").reset_index(drop=True)
            if attack else pd.DataFrame(columns=ATTACK_RUN_COLUMNS)))


def load_study(tracking_uri: str | None = None, *, experiment: str = DEFAULT_EXPERIMENT,
               study: str | None = None, cache_dir: str | Path | None = None,
               metric: str = CURVE_METRIC) -> Study:
    """Read back the finished, evaluated runs of ``study`` (``None``: all of them).

    A run qualifies when its status is FINISHED and it carries the tags ``evaluated=true``,
    ``env``, ``algo`` and ``seed`` (plus ``study=<study>`` when given). When several runs
    share an (env, algo, seed), the most recent one is kept and the others are named in
    ``Study.notes``. The ``eval/*.csv`` artifacts are cached under ``cache_dir`` (default: a
    per-store folder in this user's cache dir, ``user_cache_root()/report``; a cached file
    is used only while it is what the store holds, see ``fetch``).

    Raises:
        ConfigError: the experiment does not exist, or no run matches (the message names the
            store, the experiment, the filter and the studies that do exist).
    """
    uri = default_tracking_uri(tracking_uri)
    if study is not None:
        if not isinstance(study, str) or not study or "'" in study or '"' in study:
            raise bad_value("study", study, "a non-empty study name without quotes, or None")
    client = MlflowClient(tracking_uri=uri)
    exp = _experiment(client, uri, experiment)
    found, filt = _evaluated_runs(client, exp, uri, experiment, study)
    cache = Path(cache_dir) if cache_dir is not None else _default_cache_dir(uri)
    kept, notes = _newest_per_seed(found)
    read = _Read(notes=notes)
    for key, r in sorted(kept.items()):
        _read_run(client, r, key, cache, metric, read)
    if not read.rows:
        raise ConfigError(f"the {len(found)} evaluated runs matching {filt!r} in {uri} have no "
                          "eval/<protocol>.csv artifacts")
    return assemble_study(name=study, tracking_uri=uri, experiment=experiment, rows=read.rows,
                          tables=read.tables, curves=read.curves, metric=metric,
                          cache_dir=cache, notes=read.notes, episode_files=read.episode_files,
                          attack=read.attack)


def _experiment(client: MlflowClient, uri: str, experiment: str):
    """The store's experiment named ``experiment``; a ConfigError naming the ones it has
    when there is none."""
    try:
        exp = client.get_experiment_by_name(experiment)
    except Exception as exc:
        raise ConfigError(f"cannot read the tracking store {uri}: {exc}") from None
    if exp is None:
        names = [e.name for e in client.search_experiments()]
        raise ConfigError(f"experiment={experiment!r} is not in the tracking store {uri} "
                          f"(it has {names})")
    return exp


def _evaluated_runs(client: MlflowClient, exp, uri: str, experiment: str,
                    study: str | None) -> tuple[list, str]:
    """The experiment's finished, evaluated runs of ``study`` (newest first) and the filter
    that found them; a ConfigError naming the studies that do have such runs when none."""
    base = "attributes.status = 'FINISHED' and tags.evaluated = 'true'"
    filt = base + (f" and tags.study = '{study}'" if study is not None else "")
    found = search_runs(client, exp.experiment_id, filt)
    if not found:
        studies = sorted({r.data.tags["study"] for r in search_runs(client, exp.experiment_id, base)
                          if "study" in r.data.tags})
        what = f"study={study!r}" if study is not None else "any study"
        raise ConfigError(
            f"no finished, evaluated runs (status FINISHED, tag evaluated=true) of {what} in "
            f"experiment {experiment!r} of {uri}; studies with evaluated runs there: "
            f"{studies or 'none'}")
    return found, filt


def _newest_per_seed(found: list) -> tuple[dict[tuple[str, str, int], object], list[str]]:
    """``found`` (newest first) down to one run per (env, algo, seed), the newest, and a
    note for each run left out."""
    notes: list[str] = []
    kept: dict[tuple[str, str, int], object] = {}
    for r in found:
        tags = r.data.tags
        try:
            key = (tags["env"], tags["algo"], int(tags["seed"]))
        except (KeyError, ValueError):
            notes.append(f"run {r.info.run_id}: no env/algo/seed tags, left out")
            continue
        if key in kept:
            notes.append(f"run {r.info.run_id}: {key[0]}/{key[1]} seed {key[2]} again; the newer "
                         f"run {kept[key].info.run_id} is used")
            continue
        kept[key] = r
    return kept, notes


@dataclass
class _Read:
    """What ``load_study`` gathers run by run, in ``assemble_study``'s terms."""

    notes: list[str] = field(default_factory=list)
    rows: list[dict] = field(default_factory=list)
    tables: dict[tuple[str, str], list[pd.DataFrame]] = field(default_factory=dict)
    curves: list[pd.DataFrame] = field(default_factory=list)
    episode_files: dict[tuple[str, str], Path] = field(default_factory=dict)
    attack: list[pd.DataFrame] = field(default_factory=list)


def _read_run(client: MlflowClient, r, key: tuple[str, str, int], cache: Path, metric: str,
              read: _Read) -> None:
    """One kept run's tables, row and learning curve into ``read``; a note instead when it
    has no ``eval/<protocol>.csv``."""
    env, algo, seed = key
    run_id = r.info.run_id
    arts = {a.path: a for a in client.list_artifacts(run_id, "eval")}
    if not _read_protocols(client, r, key, arts, cache, read):
        read.notes.append(f"run {run_id}: tagged evaluated but has no eval/<protocol>.csv, "
                          "left out")
        return
    art = arts.get("eval/attack.csv")
    if art is not None:
        raw = read_table(fetch(client, run_id, art, cache, attack_stamp(r.data.metrics)))
        read.attack.append(attack_run_table(raw, env, algo, seed, run_id))
    # an imported run keeps the id it had where it was trained (mmddpg_rl.bundle)
    read.rows.append({"env": env, "algo": algo, "seed": seed, "run_id": run_id,
                      "start_time": r.info.start_time, "study": r.data.tags.get("study"),
                      "source_run_id": r.data.tags.get("source_run_id", run_id)})
    hist = client.get_metric_history(run_id, metric)
    read.curves.append(curve_frame(env, algo, seed, run_id, [m.step for m in hist],
                                   [m.value for m in hist]))


def _read_protocols(client: MlflowClient, r, key: tuple[str, str, int], arts: dict,
                    cache: Path, read: _Read) -> bool:
    """The run's per-protocol tables (and its cached per-episode ones) into ``read``;
    whether it has any."""
    env, algo, seed = key
    run_id = r.info.run_id
    have = False
    for protocol in PROTOCOLS:
        art = arts.get(f"eval/{protocol}.csv")
        if art is None:
            continue
        stamp = r.data.metrics.get(f"eval/{protocol}/mean_cost")
        raw = read_table(fetch(client, run_id, art, cache, stamp))
        read.tables.setdefault((env, protocol), []).append(
            run_table(env, protocol, raw, run_id, algo, seed))
        have = True
        ep = arts.get(f"eval/{protocol}_episodes.csv")
        if ep is not None:
            read.episode_files[(run_id, protocol)] = fetch(client, run_id, ep, cache, stamp)
    return have


# =========================================================================== statistics
