"""MLflow tracking: one SQLite store for all runs, batched metric writes, safe resume.

The default store is ``sqlite:///<project>/mlflow.db`` (absolute, so Hydra's per-job working
directories all write into one database) with artifacts under ``<project>/mlartifacts``;
``MLFLOW_TRACKING_URI`` or ``mlflow.tracking_uri=`` replaces it (:func:`tracking_uri`
resolves a config's value; :func:`check_tracking_uri` refuses, in one line, one MLflow cannot
use).

A new SQLite store is created (MLflow's schema migration) by one process at a time: a
``fcntl`` lock on ``<database>.lock`` beside it, taken by every entry point's first client
(:func:`open_store`), so simultaneous runs into a fresh store do not race on its tables.
"""

from __future__ import annotations

import fcntl
import os
import socket
import time
from contextlib import contextmanager
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from mlflow.entities import Metric, Param, RunTag
from mlflow.tracking import MlflowClient

from .config import PROJECT_ROOT
from .errors import bad_value
from .interrupts import shielded

_PARAMS_PER_CALL = 100  # MLflow's limit per log_batch call
_READY: set[str] = set()  # stores this process has opened (checked, schema in place)


# --------------------------------------------------------------------------- URIs
#: URI schemes MLflow can track into (``file:`` stores are refused by MLflow 3.13+)
TRACKING_SCHEMES = ("sqlite", "http", "https", "postgresql", "mysql", "mssql", "databricks")


def _uri_key(uri: str) -> str:
    env = os.environ.get("MLFLOW_TRACKING_URI")
    return "MLFLOW_TRACKING_URI" if env and uri == env else "mlflow.tracking_uri"


def check_tracking_uri(uri: str, key: str | None = None, *, timeout: float = 10.0) -> None:
    """Refuse, in one line, a tracking URI MLflow cannot use: an unknown scheme, a SQLite
    path whose directory does not exist (never created for it), a server that does not
    answer within ``timeout`` seconds."""
    key = key or _uri_key(uri)
    allowed = ("sqlite:////absolute/path/mlflow.db, http(s)://host:port of an MLflow server, "
               "or a database URL (postgresql://, mysql://, mssql://)")
    scheme = uri.split("://", 1)[0].lower() if "://" in uri else ""
    base = scheme.split("+", 1)[0]
    if base not in TRACKING_SCHEMES:
        raise bad_value(key, uri, allowed)
    if base == "sqlite":
        path = uri[len("sqlite:///"):] if uri.startswith("sqlite:///") else ""
        if not path:
            raise bad_value(key, uri, allowed)
        if path != ":memory:" and not Path(path).parent.is_dir():
            raise bad_value(key, uri, f"a database in an existing directory "
                            f"({Path(path).parent} does not exist; create it first)")
    elif base in ("http", "https"):
        parsed = urlparse(uri)
        try:
            port = parsed.port or (443 if base == "https" else 80)
        except ValueError:
            port = None
        if not parsed.hostname or port is None:
            raise bad_value(key, uri, allowed)
        try:
            socket.create_connection((parsed.hostname, port), timeout=timeout).close()
        except OSError as exc:
            raise bad_value(key, uri, f"a reachable MLflow server (none answers at "
                            f"{parsed.hostname}:{port}: {exc.strerror or exc})") from None


def tracking_uri(cfg_uri: str | None) -> str:
    """Config value, else ``$MLFLOW_TRACKING_URI``, else the project's SQLite store."""
    if cfg_uri:
        return cfg_uri
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    return f"sqlite:///{PROJECT_ROOT / 'mlflow.db'}"


# --------------------------------------------------------------------------- the store
@contextmanager
def _store_lock(uri: str):
    """Held while a SQLite store's schema may be created or migrated (no-op otherwise)."""
    if not uri.startswith("sqlite:///") or uri.endswith(":memory:"):
        yield
        return
    fd = os.open(uri[len("sqlite:///"):] + ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def open_store(uri: str) -> MlflowClient:
    """A client of the store at ``uri``: the URI checked, and the store (its schema)
    created under the store's lock the first time this process opens it."""
    if uri in _READY:
        return MlflowClient(tracking_uri=uri)
    check_tracking_uri(uri)
    with _store_lock(uri):
        client = MlflowClient(tracking_uri=uri)
        retry(client.search_experiments, max_results=1)  # creates / migrates the schema
    _READY.add(uri)
    return client


def retry(fn, *args, attempts: int = 20, **kwargs):
    """``fn(*args, **kwargs)``, retried while SQLite under concurrent writers answers
    "database is locked" (every MLflow write of the project goes through it, and the reads
    of a run being trained), shielded from stop signals (:mod:`mmddpg_rl.interrupts`)."""
    with shielded():
        for i in range(attempts):
            try:
                return fn(*args, **kwargs)
            except Exception as exc:  # MLflow wraps sqlite errors in several types
                msg = str(exc).lower()
                if i == attempts - 1 or not ("locked" in msg or "duplicate column" in msg):
                    raise
                time.sleep(0.2 * (i + 1))




def _default_artifact_root(uri: str) -> str | None:
    # Only for the project's own SQLite store: keep artifacts beside it, not in the CWD.
    if uri.startswith("sqlite:///") and Path(uri[len("sqlite:///"):]).parent == PROJECT_ROOT:
        return (PROJECT_ROOT / "mlartifacts").as_uri()
    if uri.startswith("sqlite:///"):
        return (Path(uri[len("sqlite:///"):]).parent / "mlartifacts").as_uri()
    return None


#: The longest experiment name MLflow accepts (longer ones fail inside it, a traceback)
MAX_EXPERIMENT_NAME = 500
#: MLflow 3's UI opens an experiment in its GenAI view unless this tag says otherwise:
#: ``custom_model_development`` is the classic one (runs, metrics, charts)
EXPERIMENT_KIND = {"mlflow.experimentKind": "custom_model_development"}


def check_experiment_name(name) -> str:
    if not isinstance(name, str) or not name.strip() or len(name) > MAX_EXPERIMENT_NAME:
        shown = name if not isinstance(name, str) or len(name) <= 60 else \
            f"{name[:40]}... ({len(name)} characters)"
        raise bad_value("mlflow.experiment", shown, "a non-empty experiment name of at most "
                        f"{MAX_EXPERIMENT_NAME} characters")
    return name


def ensure_experiment(uri: str, name: str) -> str:
    """Create the store and experiment if needed (in MLflow's classic view,
    ``EXPERIMENT_KIND``); return the experiment id."""
    check_experiment_name(name)
    client = open_store(uri)
    exp = retry(client.get_experiment_by_name, name)
    if exp is not None:
        return exp.experiment_id
    try:
        return retry(client.create_experiment, name, artifact_location=_default_artifact_root(uri),
                     tags=EXPERIMENT_KIND)
    except Exception:
        exp = retry(client.get_experiment_by_name, name)  # created concurrently by another job
        if exp is None:
            raise
        return exp.experiment_id


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    out: dict[str, str] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = str(v)
    return out


class RunTracker:
    """One MLflow run: params and tags once, metrics in batches, resume without duplicates.

    On resume it reads back the last logged step of every metric and drops anything at or
    before it, so steps replayed after a crash are never written twice.
    """

    def __init__(self, uri: str | None, experiment: str, *, run_id: str | None = None,
                 run_name: str | None = None, tags: Mapping[str, str] | None = None):
        self.uri = tracking_uri(uri)
        self.client = open_store(self.uri)
        self.experiment_id = ensure_experiment(self.uri, experiment)
        self._last_step: dict[str, int] = {}
        self._pending: list[Metric] = []
        if run_id is None:
            run = retry(self.client.create_run, self.experiment_id, run_name=run_name,
                         tags=dict(tags or {}))
            self.run_id = run.info.run_id
            self.resumed = False
        else:
            self.run_id = run_id
            self.resumed = True
            retry(self.client.update_run, run_id, status="RUNNING")
            run = retry(self.client.get_run, run_id)
            for key in run.data.metrics:
                hist = retry(self.client.get_metric_history, run_id, key)
                self._last_step[key] = max(m.step for m in hist)

    @property
    def artifact_uri(self) -> str:
        return retry(self.client.get_run, self.run_id).info.artifact_uri

    def log_text(self, text: str, artifact_file: str) -> None:
        retry(self.client.log_text, self.run_id, text, artifact_file)

    def log_params(self, params: Mapping[str, Any]) -> None:
        if self.resumed:
            return  # params are immutable in MLflow and were logged by the first attempt
        items = [Param(k, str(v)[:6000]) for k, v in flatten(params).items()]
        for i in range(0, len(items), _PARAMS_PER_CALL):
            retry(self.client.log_batch, self.run_id, params=items[i:i + _PARAMS_PER_CALL])

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        retry(self.client.log_batch, self.run_id,
               tags=[RunTag(k, str(v)) for k, v in tags.items()])

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        now = int(time.time() * 1000)
        for k, v in metrics.items():
            if step <= self._last_step.get(k, -1):
                continue
            self._pending.append(Metric(k, float(v), now, int(step)))
            self._last_step[k] = step

    def flush(self) -> None:
        for i in range(0, len(self._pending), 1000):
            retry(self.client.log_batch, self.run_id, metrics=self._pending[i:i + 1000])
        self._pending = []

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        retry(self.client.log_artifact, self.run_id, str(path), artifact_path)

    def log_artifacts(self, path: str | Path, artifact_path: str | None = None) -> None:
        retry(self.client.log_artifacts, self.run_id, str(path), artifact_path)

    def list_artifacts(self, path: str | None = None) -> list:
        return retry(self.client.list_artifacts, self.run_id, path)

    def delete_artifacts(self, path: str) -> None:
        """Remove the artifact ``path`` of this run (a file or a directory)."""
        from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

        repo = get_artifact_repository(self.artifact_uri)
        retry(repo.delete_artifacts, path)

    def finish(self, status: str = "FINISHED") -> None:
        self.flush()
        retry(self.client.set_terminated, self.run_id, status)

    def note_failure(self, exc: BaseException) -> None:
        """Tag the run with why it failed (``failure``: the exception's first line), before
        it is finished FAILED; a store that cannot take the tag does not hide ``exc``."""
        lines = str(exc).strip().splitlines()
        text = f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__
        try:
            retry(self.client.set_tag, self.run_id, "failure", text[:5000])
        except Exception:  # the run is still finished FAILED by the caller
            pass
