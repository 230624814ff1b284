"""Typed schemas behind the Hydra config tree, and the checks run before any work.

Each config group (``env``, ``algo``) is backed by a dataclass in Hydra's ConfigStore, so a
misspelt key is a composition error rather than a silently ignored value. The ``algo``
schemas come from the algorithm registry (:mod:`mmddpg_rl.algorithms`): adding an algorithm
is one module there and one YAML under ``conf/algo``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import ListConfig, MISSING

from .errors import ConfigError, bad_value, check_number

PROJECT_ROOT = Path(__file__).resolve().parent.parent


@dataclass
class EnvConfig:
    """A task's definition (``conf/env/<name>.yaml``; :mod:`mmddpg_rl.envs.specs`) and the
    run's own mismatch. Definition keys left null take the named task's values."""

    name: Optional[str] = MISSING
    id: Optional[str] = None  # the Gymnasium MuJoCo id
    label: Optional[str] = None
    max_episode_steps: Optional[int] = None  # null: Gymnasium's registered time limit
    bodies: Optional[list[str]] = None  # the bodies the force adversary pushes
    force_axes: Optional[list[str]] = None  # world axes per body ("xz"), or one for all
    force_bound: Optional[float] = None  # training bound, N per axis
    arm_joints: Optional[list[str]] = None  # damping mismatch joints; null: every actuated
    terminates: Optional[bool] = None
    positive_rewards: Optional[bool] = None  # cost = −reward mostly < 0 (MMDDPG: |M1|)
    disturbance: Optional[Any] = None  # the force protocol's grid (docs/evaluation.md)
    gear_scales: Optional[list[float]] = None
    damping_scales: Optional[list[float]] = None
    mass_scales: Optional[list[float]] = None
    friction_scales: Optional[list[float]] = None
    attack_bounds: Optional[list[float]] = None
    scan_bounds: Optional[list[float]] = None
    # the simple state-feedback attackers beside the trained one (docs/attack.md)
    attack_family: Optional[Any] = None
    gear_scale: float = 1.0
    damping_scale: float = 1.0
    mass_scale: float = 1.0
    friction_scale: float = 1.0
    body: Optional[str] = None  # one body replacing the task's (SPEC §2)


@dataclass
class ExplorationConfig:
    """Ornstein–Uhlenbeck noise, σ in units of each player's bound (SPEC §3)."""

    sigma: float = 0.2
    theta: float = 0.15
    dt: float = 0.01


@dataclass
class AlgoConfig:
    """Settings shared by every algorithm, declared here once (paper Table II).

    Sources: [T2] paper Table II; [S] SPEC §3 (the usual OU defaults, not in the paper);
    [ours] our choice. An algorithm's own keys live in its module's subclass
    (:mod:`mmddpg_rl.algorithms`), their values and sources in ``conf/algo/<name>.yaml``.
    """

    name: str = MISSING
    gamma: float = 0.99  # [T2]
    tau: float = 0.005  # [T2] soft update of every target after every gradient step
    critic_lr: float = 1e-3  # [T2] every critic
    user_lr: float = 1e-4  # [T2]
    adversary_lr: float = 1e-4  # [T2] (unused without an adversary)
    actor_hidden: list[int] = field(default_factory=lambda: [256, 256])  # [T2] every actor
    critic_hidden: list[int] = field(default_factory=lambda: [256, 256])  # [T2]
    actor_activation: str = "tanh"  # [T2] tanh in actor hidden layers
    critic_activation: str = "relu"  # [ours] the paper does not say; ReLU is the DDPG norm
    # [T2] sigma in units of each player's bound; [S] theta, dt. Action-robust adversaries
    # act without noise [Tessler]
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)

    @classmethod
    def check(cls, a) -> None:
        """Raise ``ConfigError`` for a value of ``a`` (this schema's keys) that cannot work.
        Subclasses check their own keys after ``super().check(a)``."""
        from .models import _ACTIVATIONS

        for key in ("critic_lr", "user_lr", "adversary_lr", "tau", "gamma"):
            _positive(f"algo.{key}", a[key])
        for key in ("tau", "gamma"):
            if a[key] > 1:
                raise bad_value(f"algo.{key}", a[key], "a number in (0, 1]")
        for key in ("actor_hidden", "critic_hidden"):
            if len(a[key]) == 0 or any(not isinstance(h, int) or h <= 0 for h in a[key]):
                raise bad_value(f"algo.{key}", list(a[key]), "a non-empty list of integers > 0")
        for key in ("actor_activation", "critic_activation"):
            if a[key] not in _ACTIVATIONS:
                raise bad_value(f"algo.{key}", a[key], f"one of {sorted(_ACTIVATIONS)}")
        ex = a.exploration
        for key in ("theta", "dt"):
            _positive(f"algo.exploration.{key}", ex[key])
        if not isinstance(ex.sigma, (int, float)) or ex.sigma < 0:
            raise bad_value("algo.exploration.sigma", ex.sigma, "a number >= 0")


@dataclass
class MlflowConfig:
    # None: $MLFLOW_TRACKING_URI if set, else sqlite:///<project>/mlflow.db
    tracking_uri: Optional[str] = None
    experiment: str = "mmddpg_rl"
    run_name: Optional[str] = None
    # tags added to the run (e.g. sweep ids); values must be strings
    tags: dict[str, str] = field(default_factory=dict)
    parent_run_id: Optional[str] = None  # nest the run under this one in the UI


@dataclass
class TrainConfig:
    env: EnvConfig = MISSING
    algo: AlgoConfig = MISSING
    seed: int = 0
    # train these seeds together in one process (one MLflow run each); replaces `seed`
    seeds: Optional[list[int]] = None
    total_steps: int = 100_000
    learning_starts: int = 5_000
    batch_size: int = 128
    buffer_size: int = 1_000_000
    updates_per_step: int = 1
    checkpoint_every: int = 5_000
    # a checkpoint directory (or a run's checkpoint root); a list of them resumes seeds
    # trained together; null starts a new run
    resume: Any = None
    checkpoint_dir: Optional[str] = None  # null: <project>/checkpoints
    keep_checkpoints: int = 2
    # periodic checkpoint copies kept in MLflow besides `final` (null: keep_checkpoints)
    keep_artifact_checkpoints: Optional[int] = None
    log_every: int = 1_000
    # auto: the cores this run may use (its share when jobs run at once); N; 0: torch's own
    torch_threads: Any = "auto"
    device: str = "cpu"  # cpu | cuda | cuda:N (MuJoCo steps on the CPU either way)
    matmul_precision: str = "highest"  # highest | high | medium (see mmddpg_rl/runtime.py)
    progress: str = "auto"  # auto | bar | log | none
    evaluate_at_end: bool = False
    eval_episodes: Optional[int] = None  # per configuration at the end; null: the paper's
    mlflow: MlflowConfig = field(default_factory=MlflowConfig)


@dataclass
class AttackProtocolConfig:
    """The ``attack`` protocol (:mod:`mmddpg_rl.evaluation.attack`, docs/attack.md)."""

    bounds: Optional[list[float]] = None  # N per force axis; None: the task's defaults
    steps: int = 20_000  # attacker training steps per bound and seed
    learning_starts: int = 5_000  # of which uniform random forces, no updates
    batch_size: int = 128
    hidden: list[int] = field(default_factory=lambda: [128, 128])  # the attacker's networks
    attacker_seeds: list[int] = field(default_factory=lambda: [0, 1])
    episodes: int = 100  # evaluation episodes per condition


@dataclass
class AttackScanConfig:
    """``recipes/attack_scan.py``: the measured attack bound (docs/attack.md)."""

    bundle: str = "results/paper"  # the published policy comes from here
    task: str = "reacher"  # the env (``env`` is the training config group)
    algo: str = "ddpg"
    seed: int = 0  # which training seed's policy
    threshold: float = 0.2  # the rise to reach: +20 %
    stop_at_first: bool = True
    output: str = "results/attack_scan"
    attack: AttackProtocolConfig = field(default_factory=AttackProtocolConfig)  # bounds: the scan


@dataclass
class EvaluateConfig:
    run_id: Optional[str] = None
    checkpoint: Optional[str] = None
    bundle: Optional[str] = None  # a published policy: bundle=results/paper run=<env>/<algo>/seed<k>
    run: Optional[str] = None
    protocols: list[str] = field(default_factory=lambda: ["disturbance", "mismatch"])
    episodes: Optional[int] = None
    seed: int = 0
    num_envs: Optional[int] = None
    progress: bool = True
    output_dir: Optional[str] = None
    attack: AttackProtocolConfig = field(default_factory=AttackProtocolConfig)
    mlflow: MlflowConfig = field(default_factory=MlflowConfig)


@dataclass
class StudyConfig:
    """The paper's grid: every (env, algo, seed), trained then evaluated."""

    name: str = "paper"
    envs: list[str] = field(default_factory=lambda: ["reacher", "pusher"])
    algos: list[str] = field(default_factory=lambda: _paper_algorithms())
    seeds: int = 10  # seeds 0 .. seeds-1
    seeds_together: bool = True  # train an (env, algo)'s new seeds in one process
    total_steps: int = 100_000
    eval_episodes: Optional[int] = None  # null: the paper's 500 / 100 per configuration
    # the paper's two; add "attack" for the trained attacker too (docs/attack.md), which a
    # run then needs, at the settings of `attack`, to be done
    protocols: list[str] = field(default_factory=lambda: ["disturbance", "mismatch"])
    attack: AttackProtocolConfig = field(default_factory=AttackProtocolConfig)
    jobs: int = 1  # runs in parallel (processes)
    torch_threads: Any = "auto"  # per run; auto: cores // jobs (at least 1)
    train_overrides: list[str] = field(default_factory=list)  # extra recipes/train.py args
    dry_run: bool = False  # list what would run, run nothing
    mlflow: MlflowConfig = field(default_factory=MlflowConfig)


@dataclass
class AblationConfig:
    """Variants of one algorithm, each a study of its own (:mod:`mmddpg_rl.ablation`)."""

    name: str = MISSING
    algorithm: str = MISSING
    envs: list[str] = field(default_factory=lambda: ["reacher", "pusher"])
    seeds: int = 5
    total_steps: int = 30_000
    learning_starts: int = 5_000
    eval_episodes: Optional[int] = 100
    jobs: int = 2
    torch_threads: Any = "auto"  # per run; auto: cores // jobs (at least 1)
    variants: dict[str, list[str]] = field(default_factory=dict)
    export: bool = True  # write results/ablations/<name>/ after each finished piece
    export_only: bool = False  # write it from the store, train nothing
    trained_commit: Optional[str] = None  # the code that trained (null: this checkout's HEAD)
    output_dir: Optional[str] = None
    dry_run: bool = False
    mlflow: MlflowConfig = field(default_factory=MlflowConfig)


def _paper_algorithms() -> list[str]:
    from .algorithms import paper_algorithms

    return paper_algorithms()


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="evaluate_schema", node=EvaluateConfig)
    cs.store(name="study_schema", node=StudyConfig)
    cs.store(name="ablation_schema", node=AblationConfig)
    cs.store(name="attack_scan_schema", node=AttackScanConfig)
    # The group schemas live outside the groups (the group YAMLs extend them through
    # `/env_schema@_here_`, `/<algo>_schema@_here_`), so `env=` and `algo=` offer only the
    # YAML configs, never a schema.
    cs.store(name="env_schema", node=EnvConfig)
    from .algorithms import REGISTRY

    for name, algo in REGISTRY.items():
        cs.store(name=f"{name}_schema", node=algo.config)


# --------------------------------------------------------------------------- validation
def _positive(key: str, value: Any, *, integer: bool = False) -> None:
    kind = "an integer" if integer else "a finite number"
    check_number(key, value, f"{kind} > 0", lambda v: v > 0, integer=integer)


def validate(cfg) -> None:
    """Raise ``ConfigError`` for any value that cannot work, before anything is built."""
    from .algorithms import get_algorithm
    from .envs import check_env_config
    from .runtime import check_matmul_precision, check_torch_threads, resolve_device

    check_env_config(cfg.env)
    algo = get_algorithm(cfg.algo.name)
    for key in ("total_steps", "batch_size", "buffer_size", "checkpoint_every", "log_every",
                "updates_per_step", "keep_checkpoints"):
        _positive(key, cfg[key], integer=True)
    if not isinstance(cfg.learning_starts, int) or cfg.learning_starts < 0:
        raise bad_value("learning_starts", cfg.learning_starts, "an integer >= 0")
    if cfg.learning_starts > cfg.total_steps:
        raise bad_value("learning_starts", cfg.learning_starts,
                        f"at most total_steps={cfg.total_steps}")
    if cfg.batch_size > cfg.buffer_size:
        raise bad_value("batch_size", cfg.batch_size, f"at most buffer_size={cfg.buffer_size}")
    if not isinstance(cfg.seed, int) or cfg.seed < 0:
        raise bad_value("seed", cfg.seed, "an integer >= 0")
    if cfg.get("seeds") is not None:
        seeds = list(cfg.seeds)
        if not seeds or any(not isinstance(s, int) or s < 0 for s in seeds) or (
                len(set(seeds)) != len(seeds)):
            raise bad_value("seeds", seeds, "a non-empty list of distinct integers >= 0")
        if cfg.resume is not None and not isinstance(cfg.resume, ListConfig | list):
            raise bad_value("seeds", seeds, "null with resume= (a checkpoint resumes one seed)")
    keep = cfg.get("keep_artifact_checkpoints")
    if keep is not None and (isinstance(keep, bool) or not isinstance(keep, int) or keep < 0):
        raise bad_value("keep_artifact_checkpoints", keep,
                        "an integer >= 0 (0: only final), or null (= keep_checkpoints)")
    check_torch_threads(cfg.torch_threads)
    if cfg.progress not in ("auto", "bar", "log", "none"):
        raise bad_value("progress", cfg.progress, "one of auto, bar, log, none")
    resolve_device(cfg.device)
    check_matmul_precision(cfg.matmul_precision)
    check_tracking_uri(tracking_uri(cfg.mlflow.tracking_uri))
    algo.config.check(cfg.algo)
    for key in ("gear_scale", "damping_scale", "mass_scale", "friction_scale"):
        _positive(f"env.{key}", cfg.env.get(key, 1.0))
    if cfg.eval_episodes is not None:
        _positive("eval_episodes", cfg.eval_episodes, integer=True)
    resume = cfg.resume
    paths = list(resume) if isinstance(resume, ListConfig | list) else [resume]
    if resume is not None and (not paths or any(
            not isinstance(p, str) or not Path(p).exists() for p in paths)):
        raise bad_value("resume", resume if isinstance(resume, str) else list(resume),
                        "an existing checkpoint directory, or a list of them (seeds trained "
                        "together)")


#: URI schemes MLflow can track into (``file:`` stores are refused by MLflow 3.13+)
TRACKING_SCHEMES = ("sqlite", "http", "https", "postgresql", "mysql", "mssql", "databricks")


def _uri_key(uri: str) -> str:
    env = os.environ.get("MLFLOW_TRACKING_URI")
    return "MLFLOW_TRACKING_URI" if env and uri == env else "mlflow.tracking_uri"


def check_tracking_uri(uri: str, key: str | None = None, *, timeout: float = 10.0) -> None:
    """Refuse, in one line, a tracking URI MLflow cannot use: an unknown scheme, a SQLite
    path whose directory does not exist (never created for it), a server that does not
    answer within ``timeout`` seconds."""
    import socket
    from urllib.parse import urlparse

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


__all__ = [
    "AlgoConfig",
    "ConfigError",
    "EnvConfig",
    "TrainConfig",
    "register_configs",
    "tracking_uri",
    "validate",
]
