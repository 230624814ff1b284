"""Shared fixtures: a real SQLite MLflow store per test, Hydra-composed configs, and one tiny
study trained and bundled once per test run (``tiny_study``)."""

from __future__ import annotations

import atexit
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("RL_WARNINGS", "0")
_WORKER_ENV = dict(os.environ)  # as this worker started (conftest._Zygote)


def _pin_xdist_worker() -> set[int] | None:
    """Under pytest-xdist (``make test``: one worker per core), each worker and the
    processes it starts run on their own share of the cores, as on a machine of that size:
    ``torch_threads=auto`` then means this share, and no worker's torch threads stall on a
    core another worker keeps busy (docs/speed.md). The cores the run was given, or None."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    if not worker.startswith("gw") or not hasattr(os, "sched_setaffinity"):
        return None
    cores = sorted(os.sched_getaffinity(0))
    if count < 2 or count > len(cores):
        return None
    os.sched_setaffinity(0, cores[int(worker[2:]) % count::count])
    return set(cores)


#: every core of the run, where this worker was pinned to its share (None: not pinned)
ALL_CORES = _pin_xdist_worker()  # before any test module imports torch


def pytest_collection_modifyitems(config, items):
    """The tests marked ``slow`` (a minute or more each) run first, the rest after them in
    their usual order: the workers then start on the long ones and end on short ones that
    the idle worker can steal (``--dist worksteal``), instead of one worker finishing a long
    learning run while the other waits. The sort is stable, so every worker collects the
    same order, as xdist requires."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


@pytest.fixture(autouse=True, scope="session")
def _study_jobs_forked():
    """Study jobs started by the tests fork from this worker's recipe zygote
    (``tests/zygote_exec.py``) instead of paying a fresh interpreter's imports each."""
    _ZYGOTE.start_for_jobs()


@pytest.fixture(autouse=True, scope="session")
def _attack_partial_dir(tmp_path_factory):
    """Finished attack bounds kept for a resume (run_evaluation.attack_results) go to a
    temporary directory, not the checkout's checkpoints/ (subprocesses inherit it)."""
    os.environ["MMDDPG_ATTACK_PARTIAL"] = str(tmp_path_factory.mktemp("attack_partial"))


@pytest.fixture(scope="session")
def _template_store(tmp_path_factory) -> Path:
    """An empty, fully migrated MLflow SQLite store, made once per session.

    Creating a store runs MLflow's schema migrations (several seconds); tests copy this file
    instead. Each copy is still a real, independent store.
    """
    from mlflow.tracking import MlflowClient

    path = tmp_path_factory.mktemp("template") / "mlflow.db"
    MlflowClient(tracking_uri=f"sqlite:///{path}").search_experiments()
    return path


@pytest.fixture
def new_store(_template_store):
    """``new_store(directory) -> uri`` of a fresh store in ``directory``."""

    def make(directory: Path) -> str:
        directory.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(_template_store, directory / "mlflow.db")
        return f"sqlite:///{directory / 'mlflow.db'}"

    return make


@pytest.fixture
def store(tmp_path, new_store) -> str:
    return new_store(tmp_path)


def tiny_overrides(tmp_path, uri, **extra) -> list[str]:
    """A small but real training budget writing into ``tmp_path``."""
    values = dict(total_steps=300, learning_starts=100, checkpoint_every=100, log_every=50,
                  batch_size=32, buffer_size=10_000, progress="log", torch_threads=1)
    values.update(extra)
    out = [f"{k}={v}" for k, v in values.items()]
    return out + [f"mlflow.tracking_uri={uri}", f"checkpoint_dir={tmp_path / 'ck'}"]


def compose(overrides: list[str]):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from mmddpg_rl.config_store import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return hydra_compose("train", overrides=overrides)


#: environment read at import time (the zygote's imports fixed it): a recipe run whose
#: environment differs here is a plain subprocess
_IMPORT_TIME_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "MUJOCO_GL", "PYOPENGL_PLATFORM",
                    "RL_WARNINGS", "CUDA_VISIBLE_DEVICES", "PYTHONPATH", "PYTHONHASHSEED")
#: recipes that choose import-time settings themselves (watch: MuJoCo's OpenGL back end)
_OWN_PROCESS = {"watch.py"}


@pytest.fixture(autouse=True)
def _import_time_env_kept():
    """A test that leaves an import-time variable changed in this worker (a recipe loaded
    in-process sets MuJoCo's OpenGL, say) fails here: every later recipe run of the worker
    would differ from the zygote's environment and start as a plain subprocess."""
    before = {k: os.environ.get(k) for k in _IMPORT_TIME_ENV}
    yield
    after = {k: os.environ.get(k) for k in _IMPORT_TIME_ENV}
    changed = {k: (before[k], after[k]) for k in before if before[k] != after[k]}
    assert not changed, f"the test left these variables changed (before, after): {changed}"


class _Zygote:
    """This worker's ``tests/recipe_zygote.py``: recipe runs forked with the imports done
    (its docstring says why and what stays a process of its own). ``MMDDPG_TEST_FORK=0``
    runs every recipe as a plain subprocess instead."""

    def __init__(self):
        self.proc = None
        self.env = None
        self.lock = threading.Lock()
        self.dir = Path(tempfile.mkdtemp(prefix="recipe_zygote_"))
        self.count = 0
        atexit.register(shutil.rmtree, self.dir, True)

    def serves(self, script: str, env: dict, popen: dict) -> bool:
        if popen or script in _OWN_PROCESS or os.environ.get("MMDDPG_TEST_FORK") == "0":
            return False
        self._start()
        return all(env.get(k) == self.env.get(k) for k in _IMPORT_TIME_ENV)

    def _start(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            return
        # the worker's own environment, not the one a test may have patched when it
        # happened to make the first recipe run
        self.env = recipe_env(base=_WORKER_ENV)
        sock = self.dir / f"jobs{self.count}.sock"  # a new name for a restarted zygote
        serving = {"MMDDPG_TEST_ZYGOTE_SOCKET": str(sock),
                   "MMDDPG_ZYGOTE_IMPORT_ENV": ",".join(_IMPORT_TIME_ENV),
                   "MMDDPG_ZYGOTE_OWN": ",".join(sorted(_OWN_PROCESS))}
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name(
            "recipe_zygote.py"))], cwd=ROOT, env={**self.env, **serving},
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        ready = self.proc.stdout.readline()
        assert ready.startswith('{"ready"'), f"the recipe zygote did not start: {ready!r}"
        self._serve_study_jobs(sock)

    def _serve_study_jobs(self, sock: Path) -> None:
        """A study started from here on (in this worker or a recipe it runs) starts its
        jobs through ``tests/zygote_exec.py``: forked from this zygote, the imports done."""
        launcher = self.dir / "python"
        launcher.write_text(f'#!/bin/sh\nexec "{sys.executable}" -S '
                            f'"{Path(__file__).with_name("zygote_exec.py")}" "$@"\n')
        launcher.chmod(0o755)
        from mmddpg_rl.study import JOB_PYTHON

        os.environ.update({JOB_PYTHON: str(launcher), "MMDDPG_TEST_ZYGOTE_SOCKET": str(sock),
                           "MMDDPG_TEST_REAL_PYTHON": sys.executable})

    def start_for_jobs(self) -> None:
        if os.environ.get("MMDDPG_TEST_FORK") != "0":
            self._start()

    def start(self, script: str | Path, args: list[str], cwd: Path, env: dict) -> "_Forked":
        """``python <script> <args>`` forked and running; ``script``: a recipe's file name
        or any script's path."""
        with self.lock:
            self.count += 1
            base = self.dir / f"run{self.count}"
            files = {k: str(base.with_suffix(f".{k}")) for k in ("out", "err", "status")}
            req = {"script": str(ROOT / "recipes" / script), "args": [str(a) for a in args],
                   "cwd": str(cwd), "env": env, **files}
            self.proc.stdin.write(json.dumps(req) + "\n")
            self.proc.stdin.flush()
            pid = json.loads(self.proc.stdout.readline())["pid"]
        return _Forked(pid, [sys.executable, req["script"], *req["args"]], files)

    def run(self, script: str, args: list[str], cwd: Path, env: dict, timeout: float):
        child = self.start(script, args, cwd, env)
        try:
            out, err = child.communicate(timeout)
        except subprocess.TimeoutExpired:
            child.kill()
            out, err = child.communicate(None)
            raise subprocess.TimeoutExpired(child.args, timeout, out, err) from None
        return subprocess.CompletedProcess(child.args, child.returncode, out, err)


class _Forked:
    """A child of the zygote, driven as a ``subprocess.Popen`` is (the calls the tests use):
    its exit status arrives in a file, its stdout and stderr are files read at the end."""

    def __init__(self, pid: int, args: list[str], files: dict[str, str]):
        self.pid, self.args, self.files = pid, args, files
        self.returncode = None

    def poll(self) -> int | None:
        status = Path(self.files["status"])
        if self.returncode is None and status.exists():
            self.returncode = int(status.read_text())
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.02)
        return self.returncode

    def communicate(self, timeout: float | None = None) -> tuple[str, str]:
        self.wait(timeout)
        out, err = (Path(self.files[k]).read_text(errors="replace") for k in ("out", "err"))
        for path in self.files.values():
            os.unlink(path)
        return out, err


def recipe_env(extra: dict | None = None, base: dict | None = None) -> dict:
    # TorchRL's warnings and Hydra's full tracebacks off: tests read a recipe's own lines
    return {**(os.environ if base is None else base), "RL_WARNINGS": "0",
            "HYDRA_FULL_ERROR": "0", **(extra or {})}


def start_script(script: str | Path, args: list[str], cwd: Path, env: dict | None = None, *,
                 capture_stdout: bool = False):
    """``python <script> <args>`` started from ``cwd`` and left running, driven as a
    ``subprocess.Popen`` whose ``communicate()`` gives its stderr: forked from the zygote
    where the environment allows (``script``: a recipe's file name, or a script's path).
    A plain subprocess's stdout goes to /dev/null unless ``capture_stdout`` (a long, chatty
    run must not block on a pipe nobody reads until it ends); a forked child's is kept."""
    env = recipe_env(env)
    if _ZYGOTE.serves(str(script), env, {}):
        return _ZYGOTE.start(script, args, cwd, env)
    path = ROOT / "recipes" / script
    return subprocess.Popen([sys.executable, str(path), *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE if capture_stdout else subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


_ZYGOTE = _Zygote()


def run_recipe(script: str, args: list[str], cwd: Path, timeout: float = 600, check=True,
               **popen):
    """Run a recipe as a user would, from ``cwd``: its own process (forked from this
    worker's recipe zygote, with the imports done, where the environment allows)."""
    env = recipe_env()
    if _ZYGOTE.serves(script, env, popen):
        proc = _ZYGOTE.run(script, args, cwd, env, timeout)
    else:
        proc = subprocess.run([sys.executable, str(ROOT / "recipes" / script), *args],
                              cwd=cwd, env=env, capture_output=True, text=True,
                              timeout=timeout, **popen)
    if check and proc.returncode != 0:
        raise AssertionError(f"{script} {args} failed ({proc.returncode}):\n"
                             f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def signal_train(tmp_path, args: list[str], ready, sig: int = signal.SIGTERM, *,
                 script: Path | None = None, returncode: int | None = None) -> str:
    """Start ``recipes/train.py args`` (or ``script args``), send it a real ``sig`` once
    ``ready()`` holds, and check it stopped as it should (SIGTERM: exit 143, one line, no
    traceback; SIGKILL: killed by it; else exit ``returncode``); its stderr."""
    proc = start_script(script or "train.py", args, tmp_path)
    try:
        deadline = time.time() + 900  # a loaded machine: a signal before ready() is no test
        while time.time() < deadline and proc.poll() is None and not ready():
            time.sleep(0.02)
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert ready(), "the training process was not ready to signal within 900 s"
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL, stderr[-2000:]
        return stderr
    assert proc.returncode == (143 if returncode is None else returncode), stderr[-2000:]
    assert "Traceback" not in stderr and signal.Signals(sig).name in stderr
    return stderr


def only_run(uri: str):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert len(runs) == 1, [r.info.run_id for r in runs]
    return client, runs[0]


# ============================================================================ the tiny study
def study_args(tmp_path, store, seeds, total_steps=150, algos="[ddpg,mmddpg]", jobs=2, **extra):
    """``recipes/study.py`` arguments for a tiny study ``tiny`` on Reacher writing into
    ``tmp_path`` (checkpoints in ``tmp_path/ck``) and the store ``store``."""
    train = ["learning_starts=100", "checkpoint_every=100", "log_every=50", "batch_size=32",
             "buffer_size=1000", f"checkpoint_dir={tmp_path / 'ck'}"]
    args = ["name=tiny", "envs=[reacher]", f"algos={algos}", f"seeds={seeds}",
            f"total_steps={total_steps}", "eval_episodes=2", f"jobs={jobs}",
            "train_overrides=[" + ",".join(f"'{a}'" for a in train) + "]",
            f"mlflow.tracking_uri={store}"]
    return args + [f"{k}={v}" for k, v in extra.items()]


def study_config(args: list[str]):
    """The study recipe's config for ``args``, composed as recipes/study.py composes it."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from mmddpg_rl.config_store import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return hydra_compose("study", overrides=args)


def study_runs(store):
    """``(client, runs, parents)`` of the study ``tiny`` in ``store``."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=store)
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()],
                              "tags.study = 'tiny'")
    return client, [r for r in runs if r.data.tags.get("study_parent") != "true"], \
        [r for r in runs if r.data.tags.get("study_parent") == "true"]


#: a tiny study takes about a minute, but ten times that on a machine shared with trainings
STUDY_TIMEOUT = 1800


@dataclass(frozen=True)
class TinyStudy:
    """reacher x {ddpg, mmddpg} x 2 seeds, 150 steps, trained and evaluated by the study
    recipe with a bundle: its directory (``mlflow.db``, ``mlartifacts/``, ``ck/``,
    ``bundle/``), the store's URI, the bundle and what the recipe printed."""

    root: Path
    uri: str
    bundle: Path
    out: str

    def run_ids(self) -> dict[tuple[str, int], str]:
        _, runs, _ = study_runs(self.uri)
        return {(r.data.tags["algo"], int(r.data.tags["seed"])): r.info.run_id for r in runs}

    def copy(self, dst: Path) -> TinyStudy:
        """An independent copy in ``dst`` (made if missing), for a test that changes it:
        the files, and the store's paths (artifact locations, checkpoint directories, the
        store's URI) pointed at the copy, so that what is logged through it lands there.
        The checkpoints' own meta.json keep the paths they were written with (their
        manifests hash them): a copied run can be read, evaluated and attacked, but a
        resume of it would write into the original, so a test resumes only runs it
        trained itself (the session's end-of-run check catches any that does not)."""
        shutil.copytree(self.root, dst, dirs_exist_ok=True)
        old, new = str(self.root), str(dst)
        with sqlite3.connect(dst / "mlflow.db") as db:
            tables = [t for (t,) in db.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")]
            for table in tables:
                for _, col, kind, *_ in db.execute(f"PRAGMA table_info('{table}')"):
                    if kind.upper().startswith(("VARCHAR", "TEXT", "CHAR")):
                        db.execute(f'UPDATE "{table}" SET "{col}" = replace("{col}", ?, ?) '
                                   f'WHERE instr("{col}", ?) > 0', (old, new, old))
        db.close()
        return TinyStudy(dst, f"sqlite:///{dst / 'mlflow.db'}", dst / "bundle", self.out)


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    """Size and modification time of each file under ``root`` (but locks and SQLite's
    transient journals, which a reader may touch)."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()
            and not p.name.endswith((".lock", "-journal", "-wal", "-shm"))}


@contextmanager
def kept_unchanged(root: Path, what: str):
    """Fails (at the end of the session, for a session fixture) if a file under ``root``
    was written, added or removed meanwhile: the tests sharing ``what`` only read it."""
    before = _snapshot(root)
    yield
    after = _snapshot(root)
    changed = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
    assert not changed, f"a test changed {what} that the tests share (copy it first): {changed}"


def built_once(tmp_path_factory, name: str, build) -> tuple[Path, str]:
    """``build(directory) -> str`` run once per test run, and ``(directory, its result)``.

    Under pytest-xdist (``make test``) the first worker to ask builds it, under a file lock
    in the run's temporary directory common to the workers; the others wait for it and read
    the same directory (a failed build is not tried again by every worker)."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        root = tmp_path_factory.mktemp(name)
        return root, build(root)
    from filelock import FileLock

    shared = tmp_path_factory.getbasetemp().parent  # this run's, common to its workers
    root, done, failed = shared / name, shared / f"{name}.out", shared / f"{name}.failed"
    with FileLock(str(shared / f"{name}.lock")):
        if failed.exists():
            pytest.fail(f"{name} failed to build (in another worker):\n{failed.read_text()}",
                        pytrace=False)
        if not done.exists():
            try:
                out = build(root)
            except BaseException as exc:
                failed.write_text(f"{type(exc).__name__}: {exc}")
                raise
            done.write_text(out)
    return root, done.read_text()


def _build_tiny_study(root: Path, template: Path) -> str:
    root.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(template, root / "mlflow.db")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    # every core: the other workers mostly wait for it (its two jobs take one thread each)
    wide = {} if ALL_CORES is None else {"preexec_fn": lambda: os.sched_setaffinity(0, ALL_CORES)}
    return run_recipe("study.py", study_args(root, uri, 2, bundle=str(root / "bundle")),
                      cwd=root, timeout=STUDY_TIMEOUT, **wide).stdout


@pytest.fixture(scope="session")
def tiny_study(tmp_path_factory, _template_store):
    """The tiny study, trained and bundled once per test run (once for all xdist workers)
    and shared, read-only, by the bundle, report and study tests; a test that changes it
    works on ``tiny_study.copy(tmp_path)``. At the end of the session it is checked
    unchanged: a test that wrote into it fails the run."""
    root, out = built_once(tmp_path_factory, "tiny_study",
                           lambda root: _build_tiny_study(root, _template_store))
    with kept_unchanged(root, "the tiny study"):
        yield TinyStudy(root, f"sqlite:///{root / 'mlflow.db'}", root / "bundle", out)


@pytest.fixture(scope="session")
def paper_claims(tmp_path_factory):
    """results/paper's claims at the published bootstrap (20,000 replicates, seed 0), checked
    as ``recipes/claims.py bundle=results/paper`` checks them from the project root (so the
    bundle's path prints as results/paper): computed once per test run and shared by the
    published-files test and the bootstrap-seed test."""
    import pickle

    def build(root: Path) -> str:
        from mmddpg_rl.claims import check_claims

        here = os.getcwd()
        os.chdir(ROOT)
        try:
            res = check_claims("results/paper")
        finally:
            os.chdir(here)
        root.mkdir(parents=True, exist_ok=True)
        (root / "claims.pickle").write_bytes(pickle.dumps(res))  # this run's own file
        return "built"

    root, _ = built_once(tmp_path_factory, "paper_claims", build)
    return pickle.loads((root / "claims.pickle").read_bytes())

