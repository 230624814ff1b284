"""The study report, from the MLflow store alone (SPEC §4–§5).

``load_study`` finds the finished, evaluated training runs of a study (tag ``study``) and
reads back what training and evaluation stored: the per-configuration tables
``eval/<protocol>.csv`` and the learning curve ``train/episode_discounted_cost``.
``compute_tables`` turns them into the paper's numbers (mean ± std across seeds per
configuration, worst case over each grid) and robust aggregates in the style of ``rliable``
(IQM with seed-bootstrap CIs, probability that MMDDPG improves on each baseline);
``write_report`` writes ``results.md``, ``results.csv`` and the figures.

Every number is a discounted cost: **lower is better**. ``rliable`` assumes higher is better,
so the probability of improvement is computed on negated costs, i.e.
``P(MMDDPG) = P(cost_MMDDPG < cost_baseline)`` (ties count one half).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd
import scipy.stats
from hydra.core.config_store import ConfigStore
from mlflow.tracking import MlflowClient
from rliable import metrics as rly

from . import plots
from .algorithms import REGISTRY, report_order
from .config import tracking_uri as default_tracking_uri
from .errors import ConfigError, bad_value
from .evaluation import PROTOCOLS, across_seeds, config_columns, protocol_grid

#: Known algorithms in report order (others follow, sorted), and their display names.
ALGO_ORDER = report_order()  # the registry's: the paper's own method first
ALGO_LABELS = {name: algo.label for name, algo in REGISTRY.items()}
#: The algorithm whose probability of improvement over every other one is reported.
REFERENCE = ALGO_ORDER[0]  # the paper's own method
CURVE_METRIC = "train/episode_discounted_cost"
DEFAULT_EXPERIMENT = "mmddpg_rl"
ENV_ORDER = ("reacher", "pusher")
ALL_CONFIG_COLUMNS = ("mean_magnitude", "std", "std_x", "std_y", "std_z", "gear_scale",
                      "damping_scale")


def algo_label(algo: str) -> str:
    return ALGO_LABELS.get(algo, algo)


def _ordered(names, order) -> list[str]:
    names = set(names)
    return [n for n in order if n in names] + sorted(names - set(order))


def config_label(env: str, protocol: str, row) -> str:
    """Short human name of one configuration, e.g. ``m=1, σ=0.5`` or ``gear=0.8, damping=2``."""
    if protocol == "mismatch":
        return f"gear={row['gear_scale']:g}, damping={row['damping_scale']:g}"
    if env == "reacher":
        return f"m={row['mean_magnitude']:g}, σ={row['std']:g}"
    return f"σ=[{row['std_x']:g},{row['std_y']:g},{row['std_z']:g}]"


# =========================================================================== loading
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

    @property
    def label(self) -> str:
        return self.name if self.name is not None else "all"

    @property
    def envs(self) -> list[str]:
        return _ordered(self.runs["env"].unique(), ENV_ORDER)

    def algos(self, env: str) -> list[str]:
        return _ordered(self.runs.loc[self.runs["env"] == env, "algo"].unique(), ALGO_ORDER)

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
                f = read_table(path)
                f.insert(0, "run_id", r["run_id"])
                f.insert(0, "seed", r["seed"])
                f.insert(0, "algo", r["algo"])
                frames.append(f)
        if not frames:
            return pd.DataFrame()
        return pd.concat(frames, ignore_index=True)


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


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _fetch(client: MlflowClient, run_id: str, artifact, cache_dir: Path, stamp=None) -> Path:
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
                and meta.get("sha256") == _sha256(dst)):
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
            info = {"size": local.stat().st_size, "sha256": _sha256(local), "stamp": stamp}
            os.replace(local, dst)  # atomic: concurrent readers never see half a file
            tmp_side = Path(tmp) / "side.json"
            tmp_side.write_text(json.dumps(info))
            os.replace(tmp_side, side)
    finally:
        if ours:
            os.environ.pop(var, None)
    return dst


def search_runs(client: MlflowClient, exp_id: str, filter_string: str) -> list:
    """Every run matching ``filter_string``, newest first (all pages)."""
    runs, token = [], None
    while True:
        page = client.search_runs([exp_id], filter_string, max_results=1000, page_token=token,
                                  order_by=["attributes.start_time DESC"])
        runs.extend(page)
        token = page.token
        if not token:
            return runs


def _check_grid(env: str, protocol: str, frame: pd.DataFrame, run_id: str) -> pd.DataFrame:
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
    frame = _check_grid(env, protocol, raw, run_id)
    for col, value in (("run_id", run_id), ("seed", seed), ("algo", algo), ("env", env)):
        frame.insert(0, col, value)
    return frame


def curve_frame(env: str, algo: str, seed: int, run_id: str, steps, values) -> pd.DataFrame:
    return pd.DataFrame({"env": env, "algo": algo, "seed": seed, "run_id": run_id,
                         "step": steps, "value": values})


CURVE_COLUMNS = ["env", "algo", "seed", "run_id", "step", "value"]


def assemble_study(*, name, tracking_uri, experiment, rows, tables, curves, metric, cache_dir,
                   notes=(), episode_files=None, source="") -> Study:
    """A ``Study`` from per-run pieces (shared by the store and the bundle readers)."""
    curves = [c for c in curves if len(c)]
    return Study(
        name=name, tracking_uri=tracking_uri, experiment=experiment,
        runs=pd.DataFrame(rows),
        tables={k: pd.concat(v, ignore_index=True) for k, v in tables.items()},
        curves=(pd.concat(curves, ignore_index=True) if curves
                else pd.DataFrame(columns=CURVE_COLUMNS)),
        metric=metric, cache_dir=Path(cache_dir), notes=list(notes),
        episode_files=dict(episode_files or {}), source=source)


def load_study(tracking_uri: str | None = None, *, experiment: str = DEFAULT_EXPERIMENT,
               study: str | None = None, cache_dir: str | Path | None = None,
               metric: str = CURVE_METRIC) -> Study:
    """Read back the finished, evaluated runs of ``study`` (``None``: all of them).

    A run qualifies when its status is FINISHED and it carries the tags ``evaluated=true``,
    ``env``, ``algo`` and ``seed`` (plus ``study=<study>`` when given). When several runs
    share an (env, algo, seed), the most recent one is kept and the others are named in
    ``Study.notes``. The ``eval/*.csv`` artifacts are cached under ``cache_dir`` (default: a
    per-store folder in this user's cache dir, ``user_cache_root()/report``; a cached file
    is used only while it is what the store holds, see ``_fetch``).

    Raises:
        ConfigError: the experiment does not exist, or no run matches (the message names the
            store, the experiment, the filter and the studies that do exist).
    """
    uri = default_tracking_uri(tracking_uri)
    if study is not None:
        if not isinstance(study, str) or not study or "'" in study or '"' in study:
            raise bad_value("study", study, "a non-empty study name without quotes, or None")
    client = MlflowClient(tracking_uri=uri)
    try:
        exp = client.get_experiment_by_name(experiment)
    except Exception as exc:
        raise ConfigError(f"cannot read the tracking store {uri}: {exc}") from None
    if exp is None:
        names = [e.name for e in client.search_experiments()]
        raise ConfigError(f"experiment={experiment!r} is not in the tracking store {uri} "
                          f"(it has {names})")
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

    cache = Path(cache_dir) if cache_dir is not None else _default_cache_dir(uri)
    notes: list[str] = []
    kept: dict[tuple[str, str, int], object] = {}
    for r in found:  # newest first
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

    rows, tables, curves, episode_files = [], {}, [], {}
    for (env, algo, seed), r in sorted(kept.items()):
        run_id = r.info.run_id
        arts = {a.path: a for a in client.list_artifacts(run_id, "eval")}
        have = []
        for protocol in PROTOCOLS:
            art = arts.get(f"eval/{protocol}.csv")
            if art is None:
                continue
            stamp = r.data.metrics.get(f"eval/{protocol}/mean_cost")
            raw = read_table(_fetch(client, run_id, art, cache, stamp))
            tables.setdefault((env, protocol), []).append(
                run_table(env, protocol, raw, run_id, algo, seed))
            have.append(protocol)
            ep = arts.get(f"eval/{protocol}_episodes.csv")
            if ep is not None:
                episode_files[(run_id, protocol)] = _fetch(client, run_id, ep, cache, stamp)
        if not have:
            notes.append(f"run {run_id}: tagged evaluated but has no eval/<protocol>.csv, left out")
            continue
        # an imported run keeps the id it had where it was trained (mmddpg_rl.bundle)
        rows.append({"env": env, "algo": algo, "seed": seed, "run_id": run_id,
                     "start_time": r.info.start_time, "study": r.data.tags.get("study"),
                     "source_run_id": r.data.tags.get("source_run_id", run_id)})
        hist = client.get_metric_history(run_id, metric)
        curves.append(curve_frame(env, algo, seed, run_id, [m.step for m in hist],
                                  [m.value for m in hist]))
    if not rows:
        raise ConfigError(f"the {len(found)} evaluated runs matching {filt!r} in {uri} have no "
                          "eval/<protocol>.csv artifacts")
    return assemble_study(name=study, tracking_uri=uri, experiment=experiment, rows=rows,
                          tables=tables, curves=curves, metric=metric, cache_dir=cache,
                          notes=notes, episode_files=episode_files)


# =========================================================================== statistics
def _rng(seed: int, *names: str) -> np.random.Generator:
    """A generator that depends on ``seed`` and the names only (not on what else is computed)."""
    key = [zlib.crc32(n.encode()) for n in names]
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def _percentile_ci(samples: np.ndarray, confidence: float) -> tuple[float, float]:
    lo, hi = np.percentile(samples, [50 * (1 - confidence), 50 * (1 + confidence)])
    return float(lo), float(hi)


def resample_seeds(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``reps`` bootstrap copies ``[reps, seeds, configs]`` of ``scores [seeds, configs]``.

    Training seeds are drawn with replacement **jointly across configurations**: one draw of
    seed indices per replicate, applied to every column. One seed's policy is evaluated on
    every configuration, so a grid's columns are not independent replicates; resampling them
    separately (rliable's ``StratifiedBootstrap``, made for tasks from separate training runs)
    would treat a 20-configuration grid as 20 independent replicates and shrink every CI.
    """
    n = scores.shape[0]
    idx = rng.integers(0, n, size=(reps, n))
    return scores[idx]


def iqm_interval(costs: np.ndarray, *, reps: int, rng: np.random.Generator,
                 confidence: float = 0.95) -> tuple[float, float, float]:
    """IQM of ``costs [seeds, configs]`` (``rliable.metrics.aggregate_iqm``) and its CI."""
    point = float(rly.aggregate_iqm(costs))
    boot = resample_seeds(costs, reps, rng).reshape(reps, -1)
    # the same 25 % trimmed mean as aggregate_iqm, over every replicate at once
    samples = scipy.stats.trim_mean(boot, proportiontocut=0.25, axis=1)
    return (point, *_percentile_ci(samples, confidence))


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``P(X > Y)`` (ties ½) per task, averaged over tasks, for ``[..., runs, tasks]`` batches.

    Equal to ``rliable.metrics.probability_of_improvement`` (Mann–Whitney U / (n_x n_y)).
    """
    gt = x[..., :, None, :] > y[..., None, :, :]
    eq = x[..., :, None, :] == y[..., None, :, :]
    per_task = (gt + 0.5 * eq).mean(axis=(-3, -2))
    return per_task.mean(axis=-1)


def improvement_interval(costs_x: np.ndarray, costs_y: np.ndarray, *, reps: int,
                         rng: np.random.Generator, confidence: float = 0.95):
    """Probability that X has the lower cost than Y, and its CI.

    ``rliable`` scores are higher-is-better, so it is given the negated costs:
    ``probability_of_improvement(-costs_x, -costs_y) = P(cost_X < cost_Y)``. The bootstrap
    resamples each algorithm's training seeds independently of the other's (separate
    training runs), each jointly across configurations (``resample_seeds``).
    """
    sx, sy = -np.asarray(costs_x, np.float64), -np.asarray(costs_y, np.float64)
    point = float(rly.probability_of_improvement(sx, sy))
    bx = resample_seeds(sx, reps, rng)
    by = resample_seeds(sy, reps, rng)
    samples = np.concatenate([_improvement(bx[i:i + 250], by[i:i + 250])
                              for i in range(0, reps, 250)])
    return (point, *_percentile_ci(samples, confidence))


def score_matrix(study: Study, env: str, protocol: str, algo: str) -> np.ndarray:
    """Per-seed mean costs ``[seeds, configurations]`` (seed order, grid order)."""
    t = study.tables[(env, protocol)]
    t = t[t["algo"] == algo]
    return t.pivot_table(index="seed", columns="config", values="mean_cost").to_numpy(np.float64)


@dataclass
class Tables:
    """The report's numbers (every cost: lower is better).

    Attributes:
        across_seeds: per (env, protocol, algo, configuration): the configuration columns,
            ``config``, ``config_label``, ``mean_cost`` and ``std_cost`` (mean and std,
            ``ddof=1``, over seeds of the per-seed mean costs) and ``seeds``.
        worst_case: per (env, protocol, algo): ``worst_config_label``,
            ``worst_mean_cost``/``worst_std_cost`` (the configuration with the highest
            across-seed mean, and its across-seed std), ``seed_worst_mean``/``seed_worst_std``
            (mean and std over seeds of each seed's own worst configuration),
            ``grid_mean``/``grid_std`` (over seeds of each seed's mean over the grid), ``seeds``.
        iqm: per (env, protocol, algo): ``iqm``, ``ci_low``, ``ci_high`` over the
            seeds × configurations matrix of per-seed mean costs.
        improvement: per (env, protocol, baseline): ``probability`` that the reference
            (``algo``, MMDDPG) has the lower cost, ``ci_low``, ``ci_high``.
        curves: per (env, algo, step): ``mean``, ``std`` (over seeds), ``seeds``.
    """

    across_seeds: pd.DataFrame
    worst_case: pd.DataFrame
    iqm: pd.DataFrame
    improvement: pd.DataFrame
    curves: pd.DataFrame
    reps: int
    seed: int
    confidence: float

    def tidy(self) -> pd.DataFrame:
        """Every number in one long frame (``results.csv``).

        Columns: ``table``, ``env``, ``protocol``, ``algo``, ``baseline``, ``config``,
        the configuration columns, ``step``, ``statistic``, ``value``, ``ci_low``,
        ``ci_high``, ``seeds``, ``lower_is_better``.
        """
        parts = []

        def add(frame, table, stats, **fixed):
            for stat in stats:
                f = frame.copy()
                f["table"] = table
                f["statistic"] = stat
                f["value"] = frame[stat]
                for k, v in fixed.items():
                    f[k] = v
                parts.append(f)

        a = self.across_seeds.rename(columns={"config_label": "config_name"})
        add(a, "across_seeds", ["mean_cost", "std_cost"], lower_is_better=True)
        w = self.worst_case.rename(columns={"worst_config_label": "config_name"})
        add(w, "worst_case", ["worst_mean_cost", "worst_std_cost", "seed_worst_mean",
                              "seed_worst_std", "grid_mean", "grid_std"], lower_is_better=True)
        i = self.iqm.copy()
        add(i, "iqm", ["iqm"], lower_is_better=True)
        p = self.improvement.copy()
        add(p, "probability_of_improvement", ["probability"], lower_is_better=False)
        c = self.curves.copy()
        add(c, "learning_curve", ["mean", "std"], protocol="train", lower_is_better=True)
        out = pd.concat(parts, ignore_index=True)
        cols = ["table", "env", "protocol", "algo", "baseline", "config", "config_name",
                *ALL_CONFIG_COLUMNS, "step", "statistic", "value", "ci_low", "ci_high", "seeds",
                "lower_is_better"]
        for col in cols:
            if col not in out:
                out[col] = np.nan
        for col in ("ci_low", "ci_high"):  # a CI belongs to its point estimate only
            out.loc[~out["statistic"].isin(["iqm", "probability"]), col] = np.nan
        out = out[cols].reset_index(drop=True)
        for col in ("config", "seeds"):
            out[col] = out[col].astype("Int64")
        return out


def learning_curve(study: Study, env: str, algo: str, *, points: int = 100) -> pd.DataFrame:
    """Mean and std over seeds of the learning curve on a common step grid.

    Steps are binned into ``points`` equal bins over ``(0, last step of env]``; each seed's
    values are averaged within a bin, then mean/std (``ddof=1``) are taken over the seeds
    with a value in that bin. A bin's ``step`` is the mean of the steps that fell in it, so
    fixed-length episodes (every seed ends episodes on the same steps) align exactly when
    ``points`` is at least the number of episodes.
    """
    c = study.curves[study.curves["env"] == env]
    empty = pd.DataFrame(columns=["step", "mean", "std", "seeds"])
    if c.empty:
        return empty
    last = float(c["step"].max())
    c = c[c["algo"] == algo]
    if c.empty:
        return empty
    width = last / points if last > 0 else 1.0
    c = c.assign(bin=np.clip(np.ceil(c["step"] / width) - 1, 0, points - 1).astype(int))
    per_seed = c.groupby(["bin", "seed"]).agg(step=("step", "mean"), value=("value", "mean"))
    per_seed = per_seed.reset_index()
    g = per_seed.groupby("bin")
    out = pd.DataFrame({"step": g["step"].mean(), "mean": g["value"].mean(),
                        "std": g["value"].std(ddof=1), "seeds": g["seed"].nunique()})
    return out.reset_index(drop=True)


def compute_tables(study: Study, *, reps: int = 2000, seed: int = 0, confidence: float = 0.95,
                   curve_points: int = 100, reference: str = REFERENCE) -> Tables:
    """Every table of the report. Bootstrap: ``reps`` replicates, seeded by ``seed``.

    The generator of each (env, protocol, algo[, baseline]) entry depends only on ``seed``
    and those names, so an entry does not change when other algorithms join the study.
    Comparisons that need ``reference`` or a baseline absent from an (env, protocol) are
    skipped.
    """
    if isinstance(reps, bool) or not isinstance(reps, (int, np.integer)) or reps < 1:
        raise bad_value("bootstrap_reps", reps, "an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise bad_value("bootstrap_seed", seed, "an integer >= 0")
    if not 0 < confidence < 1:
        raise bad_value("confidence", confidence, "a number in (0, 1)")
    if isinstance(curve_points, bool) or not isinstance(curve_points, int) or curve_points < 1:
        raise bad_value("curve_points", curve_points, "an integer >= 1")
    across, worst, iqm, imp, curves = [], [], [], [], []
    for env in study.envs:
        for protocol in study.protocols(env):
            algos = _ordered(study.tables[(env, protocol)]["algo"].unique(), ALGO_ORDER)
            labels = study.tables[(env, protocol)].drop_duplicates("config").set_index("config")
            labels = labels["config_label"]
            matrices = {}
            for algo in algos:
                frames = study.per_seed(env, protocol, algo)
                a = across_seeds(frames)
                a.insert(0, "config", np.arange(len(a)))
                a.insert(1, "config_label", labels.loc[a["config"]].to_numpy())
                a.insert(0, "algo", algo)
                a.insert(0, "protocol", protocol)
                a.insert(0, "env", env)
                across.append(a)
                m = score_matrix(study, env, protocol, algo)
                matrices[algo] = m
                w = a.loc[a["mean_cost"].idxmax()]
                seed_worst = m.max(axis=1)
                grid = m.mean(axis=1)
                ddof = 1 if len(m) > 1 else 0
                worst.append({
                    "env": env, "protocol": protocol, "algo": algo,
                    "config": int(w["config"]), "worst_config_label": w["config_label"],
                    "worst_mean_cost": float(w["mean_cost"]),
                    "worst_std_cost": float(w["std_cost"]),
                    "seed_worst_mean": float(seed_worst.mean()),
                    "seed_worst_std": float(seed_worst.std(ddof=ddof)) if ddof else np.nan,
                    "grid_mean": float(grid.mean()),
                    "grid_std": float(grid.std(ddof=ddof)) if ddof else np.nan,
                    "seeds": len(m)})
                point, lo, hi = iqm_interval(m, reps=reps, confidence=confidence,
                                             rng=_rng(seed, "iqm", env, protocol, algo))
                iqm.append({"env": env, "protocol": protocol, "algo": algo, "iqm": point,
                            "ci_low": lo, "ci_high": hi, "seeds": len(m),
                            "configs": m.shape[1]})
            if reference in matrices:
                for base in algos:
                    if base == reference:
                        continue
                    point, lo, hi = improvement_interval(
                        matrices[reference], matrices[base], reps=reps, confidence=confidence,
                        rng=_rng(seed, "poi", env, protocol, reference, base))
                    imp.append({"env": env, "protocol": protocol, "algo": reference,
                                "baseline": base, "probability": point, "ci_low": lo,
                                "ci_high": hi, "seeds": len(matrices[reference]),
                                "baseline_seeds": len(matrices[base])})
        for algo in study.algos(env):
            c = learning_curve(study, env, algo, points=curve_points)
            if len(c):
                c.insert(0, "algo", algo)
                c.insert(0, "env", env)
                curves.append(c)

    def frame(rows, columns):
        if not rows:
            return pd.DataFrame(columns=columns)
        if isinstance(rows[0], pd.DataFrame):
            return pd.concat(rows, ignore_index=True)
        return pd.DataFrame(rows)

    return Tables(
        across_seeds=frame(across, ["env", "protocol", "algo", "config", "config_label",
                                    "mean_cost", "std_cost", "seeds"]),
        worst_case=frame(worst, ["env", "protocol", "algo", "config", "worst_config_label",
                                 "worst_mean_cost", "worst_std_cost", "seed_worst_mean",
                                 "seed_worst_std", "grid_mean", "grid_std", "seeds"]),
        iqm=frame(iqm, ["env", "protocol", "algo", "iqm", "ci_low", "ci_high", "seeds",
                        "configs"]),
        improvement=frame(imp, ["env", "protocol", "algo", "baseline", "probability", "ci_low",
                                "ci_high", "seeds", "baseline_seeds"]),
        curves=frame(curves, ["env", "algo", "step", "mean", "std", "seeds"]),
        reps=int(reps), seed=int(seed), confidence=float(confidence))


# =========================================================================== figures
def make_figures(study: Study, tables: Tables) -> dict[str, object]:
    """``{file stem: matplotlib Figure}``: per env the disturbance bars, the mismatch
    heatmaps (one colour scale shared by the env's algorithms) and the learning curves."""
    figs = {}
    a = tables.across_seeds
    for env in study.envs:
        for protocol in study.protocols(env):
            sub = a[(a["env"] == env) & (a["protocol"] == protocol)]
            algos = _ordered(sub["algo"].unique(), ALGO_ORDER)
            per_algo = {algo_label(al): sub[sub["algo"] == al].sort_values("config")
                        for al in algos}
            seeds = sorted({int(s) for s in sub["seeds"]})
            seeds_txt = "/".join(map(str, seeds))
            if protocol == "disturbance":
                fig = plots.disturbance_bars(
                    per_algo, env, ylabel="discounted cost (lower is better)",
                    title=f"{env}: constant force per episode — mean ± 1 std over "
                          f"{seeds_txt} seeds")
                figs[f"disturbance_{env}"] = fig
            else:
                vmin, vmax = float(sub["mean_cost"].min()), float(sub["mean_cost"].max())
                fig = plots.mismatch_heatmaps(per_algo, env, vmin=vmin, vmax=vmax)
                heat_axes = fig.axes[:len(per_algo)]  # the last axes is the colour bar
                left = heat_axes[0].get_position().x0
                right = heat_axes[-1].get_position().x1
                fig.suptitle(f"{env}: model mismatch, mean over {seeds_txt} seeds "
                             "(shared colour scale; lower is better)", fontsize=10,
                             x=(left + right) / 2)
                figs[f"mismatch_{env}"] = fig
        c = tables.curves
        c = c[c["env"] == env]
        if len(c):
            curves = {algo_label(al): c[c["algo"] == al]
                      for al in _ordered(c["algo"].unique(), ALGO_ORDER)}
            fig = plots.learning_curves(curves, env, metric="episode discounted cost")
            fig.axes[0].set_title(f"{env}: training episodes, mean ± 1 std over seeds")
            figs[f"learning_{env}"] = fig
    return figs


# =========================================================================== markdown
def _num(v, digits: int = 2) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _pm(m, s) -> str:
    return _num(m) if s is None or not np.isfinite(s) else f"{_num(m)} ± {_num(s)}"


def _ci(v, lo, hi, digits: int = 2) -> str:
    return f"{_num(v, digits)} [{_num(lo, digits)}, {_num(hi, digits)}]"


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out + [""]


def markdown(study: Study, tables: Tables, figures: Sequence[str] = ()) -> str:
    """``results.md``: summary, P(MMDDPG better), per-configuration tables, figures, runs."""
    conf = f"{100 * tables.confidence:g}%"
    where = study.source or f"Store `{study.tracking_uri}`, experiment `{study.experiment}`"
    lines = [f"# Study report: {study.label}", "",
             f"{where}, study tag `{study.label}`: {len(study.runs)} finished, evaluated "
             "runs.", "",
             "All numbers are **discounted costs** (Σ γ^k c, γ = 0.99): **lower is better**. "
             "± is one standard deviation (ddof = 1) across training seeds of the per-seed "
             "mean over evaluation episodes (the paper's error bars). "
             f"IQM: interquartile mean over the seeds × configurations matrix of per-seed mean "
             f"costs, with a {conf} bootstrap percentile CI "
             f"({tables.reps} replicates, seed {tables.seed}; training seeds resampled "
             "jointly across configurations, since one seed's policy plays every "
             "configuration). P(MMDDPG better) = P(cost of MMDDPG < cost of the baseline) on "
             "one configuration, averaged over the grid (rliable's probability of "
             "improvement on negated costs, ties ½; > 0.5 favours MMDDPG), with the same "
             "bootstrap, each algorithm's seeds resampled independently of the other's.", ""]
    runs = study.runs
    lines += ["## Runs", ""]
    lines += _md_table(["env", "algorithm", "seeds"], [
        [env, algo_label(algo), ", ".join(map(str, sorted(
            runs.loc[(runs["env"] == env) & (runs["algo"] == algo), "seed"])))]
        for env in study.envs for algo in study.algos(env)])
    for env in study.envs:
        lines += [f"## {env}", ""]
        w = tables.worst_case[tables.worst_case["env"] == env]
        q = tables.iqm[tables.iqm["env"] == env]
        rows = []
        for _, r in w.iterrows():
            iq = q[(q["protocol"] == r["protocol"]) & (q["algo"] == r["algo"])].iloc[0]
            rows.append([r["protocol"], algo_label(r["algo"]), r["seeds"],
                         _pm(r["grid_mean"], r["grid_std"]),
                         f"{_pm(r['worst_mean_cost'], r['worst_std_cost'])} "
                         f"({r['worst_config_label']})",
                         _pm(r["seed_worst_mean"], r["seed_worst_std"]),
                         _ci(iq["iqm"], iq["ci_low"], iq["ci_high"])])
        lines += ["### Summary", ""]
        lines += _md_table(["protocol", "algorithm", "seeds", "grid mean ± std",
                            "worst configuration: mean ± std (config)",
                            "per-seed worst case: mean ± std", f"IQM [{conf} CI]"], rows)
        p = tables.improvement[tables.improvement["env"] == env]
        lines += ["### P(MMDDPG better)", ""]
        if len(p):
            lines += _md_table(
                ["protocol", "baseline", "seeds (MMDDPG / baseline)",
                 f"P(cost MMDDPG < cost baseline) [{conf} CI]"],
                [[r["protocol"], algo_label(r["baseline"]),
                  f"{r['seeds']} / {r['baseline_seeds']}",
                  _ci(r["probability"], r["ci_low"], r["ci_high"], 3)]
                 for _, r in p.iterrows()])
        else:
            lines += ["Skipped: needs MMDDPG and at least one baseline on the same protocol.", ""]
        a = tables.across_seeds[tables.across_seeds["env"] == env]
        for protocol in study.protocols(env):
            sub = a[a["protocol"] == protocol]
            algos = _ordered(sub["algo"].unique(), ALGO_ORDER)
            by = {al: sub[sub["algo"] == al].set_index("config") for al in algos}
            lines += [f"### {protocol}: mean ± std across seeds per configuration", ""]
            rows = []
            for c in sorted(sub["config"].unique()):
                rows.append([by[algos[0]].loc[c, "config_label"]]
                            + [_pm(by[al].loc[c, "mean_cost"], by[al].loc[c, "std_cost"])
                               if c in by[al].index else "—" for al in algos])
            lines += _md_table(["configuration", *map(algo_label, algos)], rows)
        for name in figures:
            if name.endswith(f"_{env}.png"):
                lines += [f"![{name}]({name})", ""]
    if study.notes:
        lines += ["## Runs left out", ""] + [f"- {n}" for n in study.notes] + [""]
    lines += ["## Run ids", ""]
    lines += _md_table(["env", "algorithm", "seed", "run id"],
                       [[r["env"], algo_label(r["algo"]), r["seed"],
                         f"`{r.get('source_run_id', r['run_id'])}`"]
                        for env in study.envs for algo in study.algos(env)
                        for _, r in runs[(runs["env"] == env) & (runs["algo"] == algo)]
                        .sort_values("seed").iterrows()])
    return "\n".join(lines)


def write_report(study: Study, out_dir: str | Path, *, reps: int = 2000, seed: int = 0,
                 confidence: float = 0.95, curve_points: int = 100,
                 tables: Tables | None = None) -> list[Path]:
    """Write ``results.md``, ``results.csv`` and every figure (PNG + SVG) into ``out_dir``.

    Returns the files written. ``tables`` reuses an earlier ``compute_tables``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if tables is None:
        tables = compute_tables(study, reps=reps, seed=seed, confidence=confidence,
                                curve_points=curve_points)
    files: list[Path] = []
    for stem, fig in make_figures(study, tables).items():
        files += [Path(p) for p in plots.save(fig, out / stem)]
    csv = out / "results.csv"
    tables.tidy().to_csv(csv, index=False)
    md = out / "results.md"
    md.write_text(markdown(study, tables, [f.name for f in files if f.suffix == ".png"]) + "\n")
    return [md, csv, *files]


def log_report(files: Sequence[str | Path], *, tracking_uri: str | None = None,
               experiment: str = DEFAULT_EXPERIMENT, name: str = "all") -> str:
    """Log ``files`` under ``report/`` of the run tagged ``study_report=<name>`` (created on
    first use, reused after, so one study has one report run); returns its run id."""
    from .tracking import _retry, ensure_experiment

    uri = default_tracking_uri(tracking_uri)
    client = MlflowClient(tracking_uri=uri)
    exp_id = ensure_experiment(uri, experiment)
    found = client.search_runs([exp_id], f"tags.study_report = '{name}'", max_results=1,
                               order_by=["attributes.start_time DESC"])
    if found:
        run_id = found[0].info.run_id
    else:
        run = _retry(client.create_run, exp_id, run_name=f"report-{name}",
                     tags={"study_report": name})
        run_id = run.info.run_id
        _retry(client.set_terminated, run_id, "FINISHED")
    for f in files:
        _retry(client.log_artifact, run_id, str(f), "report")
    return run_id


# =========================================================================== config
@dataclass
class ReportMlflowConfig:
    # None: $MLFLOW_TRACKING_URI if set, else sqlite:///<project>/mlflow.db
    tracking_uri: Optional[str] = None
    experiment: str = DEFAULT_EXPERIMENT


@dataclass
class ReportConfig:
    study: Optional[str] = None  # the runs' `study` tag; None: every evaluated run
    output_dir: Optional[str] = None  # None: Hydra's job directory
    bootstrap_reps: int = 2000
    bootstrap_seed: int = 0
    confidence: float = 0.95
    curve_points: int = 100  # bins of the learning curves' step grid
    cache_dir: Optional[str] = None  # None: a per-store folder in this user's cache dir
    # a results bundle (mmddpg_rl.bundle) to read instead of the store; the report then goes
    # into the bundle directory unless output_dir says otherwise, and is not logged
    bundle: Optional[str] = None
    log_to_mlflow: bool = True  # log the files under report/ of a run tagged study_report=<name>
    mlflow: ReportMlflowConfig = field(default_factory=ReportMlflowConfig)


def register_report_config() -> None:
    """The ``report_schema`` node of ``conf/report.yaml``, and its ``study_label`` resolver
    (``${study_label:${study}}``: the study name, ``all`` for null)."""
    from omegaconf import OmegaConf

    ConfigStore.instance().store(name="report_schema", node=ReportConfig)
    OmegaConf.register_new_resolver("study_label", lambda s: "all" if s is None else str(s),
                                    replace=True)


__all__ = [
    "ALGO_LABELS",
    "ALGO_ORDER",
    "ReportConfig",
    "Study",
    "Tables",
    "compute_tables",
    "improvement_interval",
    "iqm_interval",
    "resample_seeds",
    "learning_curve",
    "load_study",
    "log_report",
    "make_figures",
    "markdown",
    "register_report_config",
    "write_report",
]
