"""Each seed's MLflow run as the training loop sees it: opened (or reopened on resume) with
its params, tags and code, its episode statistics, and its checkpoints, written locally and
copied into the run's artifacts, where at most ``keep_artifact_checkpoints`` periodic copies
are kept and a copy left incomplete by a kill is repaired on resume.

The loop (:mod:`mmddpg_rl.trainer`) holds one :class:`Member` per seed and never talks to
MLflow but through it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from .checkpoint import ARTIFACT_FILES, load_checkpoint, own_run, save_checkpoint
from .config import PROJECT_ROOT
from .errors import ConfigError
from .provenance import commit_tags, version_tags
from .tracking import RunTracker
from .ui import run_url


class EpisodeStats:
    """Running sums of the current episode; finished episodes go to ``recent``."""

    def __init__(self, gamma: float):
        self.gamma = gamma
        self.recent: deque[float] = deque(maxlen=20)
        self._zero()

    def _zero(self):
        self.action_gap = 0.0
        self.cost = 0.0
        self.discounted = 0.0
        self.force_norm = 0.0
        self.length = 0

    def add(self, cost: float, disturbance_cost: float, action_gap: float = 0.0) -> None:
        self.action_gap += action_gap
        self.cost += cost
        self.discounted += self.gamma ** self.length * cost
        self.force_norm += disturbance_cost ** 0.5
        self.length += 1

    def finish(self) -> dict[str, float]:
        out = {
            "train/episode_cost": self.cost,
            "train/episode_discounted_cost": self.discounted,
            "train/episode_force_norm": self.force_norm / max(self.length, 1),
            # action-robust baselines: how far the executed action is from the user's own
            "train/episode_action_perturbation": self.action_gap / max(self.length, 1),
        }
        self.recent.append(self.discounted)
        self._zero()
        return out


@dataclass
class Member:
    """One seed's run: its config, MLflow run, episode statistics and checkpoint root."""

    cfg: DictConfig
    tracker: RunTracker
    stats: EpisodeStats
    ckpt_root: Path


def open_run(cfg: DictConfig, resume_meta: dict | None = None, tags: dict | None = None
              ) -> Member:
    roots = Path(cfg.checkpoint_dir or PROJECT_ROOT / "checkpoints")
    if resume_meta:  # before the run is reopened: a second process resuming it stops here
        own_run(roots / resume_meta["run_id"])
    tracker = RunTracker(
        cfg.mlflow.tracking_uri, cfg.mlflow.experiment,
        run_id=resume_meta["run_id"] if resume_meta else None,
        run_name=cfg.mlflow.run_name or f"{cfg.env.name}-{cfg.algo.name}-s{cfg.seed}",
        tags={"env": cfg.env.name, "algo": cfg.algo.name, "seed": str(cfg.seed),
              **dict(cfg.mlflow.tags), **(tags or {}),
              **({"mlflow.parentRunId": cfg.mlflow.parent_run_id}
                 if cfg.mlflow.get("parent_run_id") else {})},
    )
    try:  # the run exists from here on: a signal or failure while it opens ends it
        ckpt_root = roots / tracker.run_id
        own_run(ckpt_root)  # for the life of this process (checkpoint.own_run)
        # the code and the install: the bundle publishes both with the run's results
        code = {**commit_tags(), **version_tags()}
        if not tracker.resumed:
            tracker.log_params(OmegaConf.to_container(cfg, resolve=True))
            tracker.log_text(OmegaConf.to_yaml(cfg), "config.yaml")
        else:  # a resume may run other code: the first commit stays, the latest is added
            code = {f"{k}_resumed": v for k, v in code.items()}
        tracker.set_tags({"checkpoint_dir": str(ckpt_root), **code})
        member = Member(cfg, tracker, EpisodeStats(cfg.algo.gamma), ckpt_root)
        if tracker.resumed:
            _repair_artifact_checkpoints(member)
        return member
    except BaseException as exc:
        tracker.finish(ended(exc))
        raise


def announce(cfg: DictConfig, members: list[Member]) -> None:
    """Say, before the first step, what runs where: a summary of the resolved config, the
    store, and each run's id, checkpoint folder and page in the MLflow UI (a user should
    not have to look in ``checkpoints/`` to find the run they just started)."""
    a = cfg.algo
    seeds = ",".join(str(m.cfg.seed) for m in members)
    uri = members[0].tracker.uri
    browse = "" if uri.startswith(("http://", "https://")) else "; browse with `make ui`"
    lines = [
        f"{cfg.env.name}/{a.name} seed{'s' if len(members) > 1 else ''} {seeds} "
        f"({'resumed' if cfg.get('resume') else 'new'}): {cfg.total_steps} env steps, "
        f"learning_starts={cfg.learning_starts}, batch_size={cfg.batch_size}, "
        f"gamma={a.gamma}, tau={a.tau}, checkpoint_every={cfg.checkpoint_every}, "
        f"device={cfg.device}",
        f"store: {uri} (experiment {cfg.mlflow.experiment!r}{browse})",
    ]
    for m in members:
        t = m.tracker
        lines.append(f"run {t.run_id} (seed {m.cfg.seed}): checkpoints {_shown(m.ckpt_root)}, "
                     f"{run_url(t.uri, t.experiment_id, t.run_id)}")
    print("\n".join(lines), flush=True)


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when it is inside it (shorter, and what
    ``resume=`` takes from there)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def ended(exc: BaseException) -> str:
    """The MLflow status of runs stopped by ``exc``: a signal or Ctrl-C is KILLED
    (resumable), anything else FAILED."""
    return "KILLED" if isinstance(exc, KeyboardInterrupt) else "FAILED"


def write_checkpoint(member: Member, step: int, state: dict, meta: dict, buffer,
                      final: bool) -> Path:
    member.tracker.flush()
    meta = {"run_id": member.tracker.run_id, **meta,
            "config": OmegaConf.to_container(member.cfg, resolve=True), "final": final}
    path = save_checkpoint(member.ckpt_root, step, state, meta, buffer,
                           member.cfg.keep_checkpoints)
    _upload_checkpoint(member, path, "final" if final else path.name)
    _prune_artifact_checkpoints(member)
    return path


def _upload_checkpoint(member: Member, path: Path, name: str) -> None:
    # the manifest goes last: a copy that has it is complete
    for f in ARTIFACT_FILES:
        if (path / f).exists():
            member.tracker.log_artifact(path / f, f"checkpoints/{name}")


def artifact_checkpoints(tracker: RunTracker) -> dict[str, bool]:
    """The run's checkpoint copies in MLflow: name -> complete (state and meta present;
    MLflow publishes each file whole, so a kill mid-upload leaves files missing)."""
    out = {}
    for entry in tracker.list_artifacts("checkpoints"):
        if entry.is_dir:
            names = {Path(f.path).name for f in tracker.list_artifacts(entry.path)}
            out[Path(entry.path).name] = {"state.pt", "meta.json"} <= names
    return out


def _intact(path: Path) -> bool:
    try:
        load_checkpoint(path, buffer=False)
    except ConfigError:
        return False
    return True


def _prune_artifact_checkpoints(member: Member) -> None:
    """At most ``keep_artifact_checkpoints`` periodic copies (null: ``keep_checkpoints``)
    besides ``final``."""
    keep = member.cfg.get("keep_artifact_checkpoints")
    keep = member.cfg.keep_checkpoints if keep is None else int(keep)
    steps = sorted(n for n in artifact_checkpoints(member.tracker) if n.startswith("step_"))
    for name in steps[:len(steps) - keep]:
        member.tracker.delete_artifacts(f"checkpoints/{name}")


def _repair_artifact_checkpoints(member: Member) -> None:
    """A resumed run: upload again each incomplete copy whose local checkpoint is intact,
    drop the others, then bound the copies."""
    for name, complete in artifact_checkpoints(member.tracker).items():
        if complete:
            continue
        local = member.ckpt_root / name
        member.tracker.delete_artifacts(f"checkpoints/{name}")
        if name.startswith("step_") and _intact(local):
            _upload_checkpoint(member, local, name)
    _prune_artifact_checkpoints(member)


def finish(members: list[Member], status: str) -> None:
    for m in members:
        m.tracker.finish(status)
