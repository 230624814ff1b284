"""A published policy, named as the bundle names its runs: ``bundle=results/paper
run=<env>/<algo>/seed<k>`` (the bundle's ``runs/<env>/<algo>/seed<k>/``), for the recipes
that play one (evaluate.py, watch.py)."""

from pathlib import Path
from typing import Any

from mmddpg_rl.config import PROJECT_ROOT
from mmddpg_rl.errors import ConfigError


def parse_run(run: Any) -> tuple[str, str, int]:
    """``<env>/<algo>/seed<k>`` as ``(env, algo, k)``; a one-line error otherwise."""
    parts = str(run).split("/") if run is not None else []
    if len(parts) != 3 or not parts[2].startswith("seed") or not parts[2][4:].isdigit():
        raise ConfigError(f"run={run!r} is not allowed: a bundle's run as <env>/<algo>/seed<k>, "
                          f"e.g. run=reacher/mmddpg/seed0")
    return parts[0], parts[1], int(parts[2][4:])


def published(bundle: str | Path, run: Any):
    """``(user actor, its env config, label)`` of the bundle's run ``run``. A relative
    ``bundle`` that is not under the working directory is read from the project root
    (``results/paper`` from anywhere)."""
    from mmddpg_rl.bundle import load_user_actor

    env, algo, seed = parse_run(run)
    bundle = Path(bundle)
    if not bundle.is_absolute() and not bundle.exists():
        bundle = PROJECT_ROOT / bundle
    actor, info = load_user_actor(bundle, env, algo, seed)
    return actor, info["config"]["env"], f"{env}-{algo}-seed{seed}"
