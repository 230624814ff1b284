"""Every typed schema behind the Hydra config tree, in one module.

Each config (``conf/<recipe>.yaml``) and config group (``env``, ``algo``) is backed by a
dataclass here, so a misspelt key is a composition error rather than a silently ignored
value. An algorithm's own keys are a subclass of :class:`AlgoConfig` in its module
(:mod:`mmddpg_rl.algorithms`). This module holds schemas and their defaults only: Hydra
registration is :func:`mmddpg_rl.config_store.register_configs` (one call), the train
config's checks are :mod:`mmddpg_rl.validation`, and tracking URIs are resolved and checked
in :mod:`mmddpg_rl.tracking`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from omegaconf import MISSING

from .errors import bad_value, check_positive
from .models import ACTIVATIONS

PROJECT_ROOT = Path(__file__).resolve().parent.parent
#: the MLflow experiment every recipe writes to and reads from unless told otherwise
DEFAULT_EXPERIMENT = "mmddpg_rl"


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
        for key in ("critic_lr", "user_lr", "adversary_lr", "tau", "gamma"):
            check_positive(f"algo.{key}", a[key])
        for key in ("tau", "gamma"):
            if a[key] > 1:
                raise bad_value(f"algo.{key}", a[key], "a number in (0, 1]")
        for key in ("actor_hidden", "critic_hidden"):
            if len(a[key]) == 0 or any(not isinstance(h, int) or h <= 0 for h in a[key]):
                raise bad_value(f"algo.{key}", list(a[key]), "a non-empty list of integers > 0")
        for key in ("actor_activation", "critic_activation"):
            if a[key] not in ACTIVATIONS:
                raise bad_value(f"algo.{key}", a[key], f"one of {sorted(ACTIVATIONS)}")
        ex = a.exploration
        for key in ("theta", "dt"):
            check_positive(f"algo.exploration.{key}", ex[key])
        if not isinstance(ex.sigma, (int, float)) or ex.sigma < 0:
            raise bad_value("algo.exploration.sigma", ex.sigma, "a number >= 0")


@dataclass
class MlflowConfig:
    # None: $MLFLOW_TRACKING_URI if set, else sqlite:///<project>/mlflow.db
    tracking_uri: Optional[str] = None
    experiment: str = DEFAULT_EXPERIMENT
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
    algorithm: str = "ddpg"  # which algorithm's policy (``algo`` is the training config group)
    seed: int = 0  # which training seed's policy
    threshold: float = 0.2  # the rise to reach: +20 %
    stop_at_first: bool = True
    judge: str = "attacker"  # the rise judged: the trained attacker's, or "worst" (family too)
    output: str = "results/attack_scan"
    torch_threads: Any = "auto"  # the attacker's updates; auto: the cores this process may use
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
    # the attack's updates (the grids' small forwards run at one thread regardless);
    # auto: the cores this process may use; a study passes each job its share
    torch_threads: Any = "auto"
    attack: AttackProtocolConfig = field(default_factory=AttackProtocolConfig)
    mlflow: MlflowConfig = field(default_factory=MlflowConfig)


@dataclass
class StoreConfig:
    """The MLflow store a reading recipe (report, calibration) works on."""

    tracking_uri: Optional[str] = None  # None: $MLFLOW_TRACKING_URI, else the project store
    experiment: str = DEFAULT_EXPERIMENT


# --------------------------------------------------------------------------- studies
@dataclass
class StudyConfig:
    """``conf/study.yaml`` (:mod:`mmddpg_rl.study`): every (env, algo, seed) of the grid,
    trained then evaluated, and where its results bundle is."""

    name: str = "paper"
    envs: list[str] = field(default_factory=lambda: ["reacher", "pusher"])
    # the schema Hydra composes (config_store) has the registry's paper algorithms here
    algos: list[str] = field(default_factory=list)
    seeds: int = 10  # seeds 0 .. seeds-1
    seeds_together: bool = True  # train an (env, algo)'s new seeds in one process
    # seeds together in blocks of this many (seed // batch_seeds), not all of an (env, algo)'s
    batch_seeds: Optional[int] = None
    # this invocation's piece: only these of the seeds 0 .. seeds-1 (None: all of them)
    only_seeds: Optional[list[int]] = None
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
    # a results bundle: path; "auto": results/<name> if it exists; None: no bundle
    bundle: Optional[str] = "auto"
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


@dataclass
class CalibrationConfig:
    """``conf/calibration.yaml`` (:mod:`mmddpg_rl.calibration`): our DDPG against SB3's."""

    name: str = "calibration"  # the study's name (its runs' study tag)
    envs: list[str] = field(default_factory=lambda: ["reacher", "pusher"])
    seeds: int = 5  # seeds 0..seeds-1, as the SB3 reference's 0-4 (SPEC §6)
    # the SB3 reference's budgets (SPEC §6)
    budgets: list[int] = field(default_factory=lambda: [10_000, 25_000, 50_000])
    steps: list[str] = field(default_factory=lambda: ["train", "evaluate", "report"])
    jobs: int = 2  # the study's parallel batches (one per env on 2 cores)
    train_overrides: list[str] = field(default_factory=list)  # extra recipes/train.py args
    output_dir: str = "results/calibration"
    from_csv: Optional[str] = None  # report step: this calibration.csv instead of the store
    mlflow: StoreConfig = field(default_factory=StoreConfig)


@dataclass
class SB3ReferenceConfig:
    """``conf/sb3_reference.yaml`` (:mod:`mmddpg_rl.sb3_reference`): SB3's DDPG and TD3
    trained with a bundle's own DDPG and TD3 runs' settings, on the same episodes."""

    bundle: str = "results/rarl_tasks"  # the runs to give a reference; the files go beside
    envs: Optional[list[str]] = None  # null: every env of the bundle
    algos: list[str] = field(default_factory=lambda: ["ddpg", "td3"])
    seeds: Optional[list[int]] = None  # null: every bundled seed
    steps: list[str] = field(default_factory=lambda: ["train", "report"])  # each skips what is done
    jobs: int = 2  # SB3 runs at once, one torch thread each


# --------------------------------------------------------------------------- results
@dataclass
class ReportConfig:
    """``conf/report.yaml`` (:mod:`mmddpg_rl.report`)."""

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
    mlflow: StoreConfig = field(default_factory=StoreConfig)


@dataclass
class ClaimsConfig:
    """``conf/claims.yaml`` (:mod:`mmddpg_rl.claims`)."""

    bundle: Optional[str] = None  # the results bundle (required)
    output: Optional[str] = None  # None: <bundle>/CLAIMS.md
    # bootstrap replicates: enough that every bound's Monte Carlo error is small next to the
    # CIs (CLAIMS.md prints the largest); claims.statistics.DEFAULT_REPS
    bootstrap_reps: int = 20_000
    bootstrap_seed: int = 0
    confidence: float = 0.95


@dataclass
class BundleMlflowConfig:
    tracking_uri: Optional[str] = None  # None: $MLFLOW_TRACKING_URI, else the project store
    # export: where the study's runs are (None: the project's experiment); import: where
    # the bundle goes (None: its own, bundle-<study>)
    experiment: Optional[str] = None


@dataclass
class BundleConfig:
    """``conf/bundle.yaml`` (:mod:`mmddpg_rl.bundle`)."""

    # export (store -> bundle) | import (bundle -> store) | attack (the attack protocol on
    # bundled policies, written into the bundle) | calibrate (SPEC §6's reference episodes
    # of bundled policies, for a bundle exported before export wrote them) | scrub (remove
    # the machine paths older exports wrote into run.json; nothing else changes)
    action: str = "export"
    study: Optional[str] = None  # export: the runs' study tag (required)
    bundle: Optional[str] = None  # None: results/<study> under the project root
    envs: Optional[list[str]] = None  # export only these envs (None: all)
    algos: Optional[list[str]] = None  # export only these algorithms (None: all)
    seeds: Optional[list[int]] = None  # attack / calibrate only these seeds (None: all)
    # attack: recipes/evaluate.py's attack node (docs/attack.md)
    attack: AttackProtocolConfig = field(default_factory=AttackProtocolConfig)
    torch_threads: Any = "auto"  # attack: the attacker's updates (as recipes/evaluate.py's)
    cache_dir: Optional[str] = None  # downloaded eval CSVs (None: the report's user cache)
    mlflow: BundleMlflowConfig = field(default_factory=BundleMlflowConfig)


@dataclass
class CameraConfig:
    distance: float = 4.5
    elevation: float = -70.0
    azimuth: float = 90.0


@dataclass
class WatchAttackConfig:
    bound: Optional[float] = None
    steps: int = 20_000
    learning_starts: int = 5_000


@dataclass
class WatchConfig:
    """``conf/watch.yaml`` (``recipes/watch.py``)."""

    run_id: Optional[str] = None
    checkpoint: Optional[str] = None
    bundle: Optional[str] = None
    run: Optional[str] = None  # the bundle's run: <env>/<algo>/seed<k>
    condition: str = "nominal"
    force: Optional[list[float]] = None
    gear_scale: float = 1.0
    damping_scale: float = 1.0
    attack: WatchAttackConfig = field(default_factory=WatchAttackConfig)
    episodes: int = 1
    seed: int = 0
    max_steps: Optional[int] = None
    width: int = 320
    height: int = 240
    fps: Optional[float] = None
    camera: CameraConfig = field(default_factory=CameraConfig)
    output: Optional[str] = None
    log: bool = True
    mlflow: MlflowConfig = field(default_factory=MlflowConfig)


__all__ = [
    "DEFAULT_EXPERIMENT", "PROJECT_ROOT", "AblationConfig", "AlgoConfig", "AttackProtocolConfig",
    "AttackScanConfig", "BundleConfig", "BundleMlflowConfig", "CalibrationConfig",
    "CameraConfig", "ClaimsConfig", "EnvConfig", "EvaluateConfig", "ExplorationConfig",
    "MlflowConfig", "ReportConfig", "StoreConfig", "StudyConfig", "TrainConfig",
    "WatchAttackConfig", "WatchConfig",
]
