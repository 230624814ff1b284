"""Published episodes replay under this install (issue 32): a sample of the paper bundle's
episodes of every protocol and both tasks, played again from the committed user actors,
must match the published discounted costs to 1e-6. A changed dependency (MuJoCo's physics,
torch's kernels, Gymnasium's resets) then fails here instead of silently moving the
published numbers; requirements/lock.txt holds the versions that replay."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from conftest import ROOT
from mmddpg_rl import replay as rp
from mmddpg_rl.errors import ConfigError

BUNDLE = ROOT / "results" / "paper"
TOL = 1e-6
ALGOS = ("ddpg", "mmddpg", "nr_ddpg", "pr_ddpg", "rarl")
#: per protocol, rows of the per-episode table: a few spread over its configurations (the
#: disturbance table is 3 or 20 configurations x 500 episodes, mismatch 25 x 100), the
#: attack's nominal and random rows of the smallest and largest bound (rows 0-299 are the
#: smallest bound's, nominal then random; the largest bound's nominal rows start at 800)
ROWS = {
    "disturbance": [0, 499, 1001, 1499],
    "mismatch": [0, 612, 1333, 2499],
    "calibration": [0, 17, 49],
    "attack": [3, 99, 100, 199, 801, 899, 900, 999],
}


def _cases():
    # every algorithm on every (env, protocol) over the parametrisation, seeds spread
    for env in ("reacher", "pusher"):
        for i, protocol in enumerate(rp.REPLAY_PROTOCOLS):
            algo = ALGOS[(i + (env == "pusher")) % len(ALGOS)]
            yield env, algo, (3 * i + 7 * (env == "pusher")) % 10, protocol


#: Pusher episodes whose published cost moved by 0.02-0.7 when their tables, made under
#: mujoco 4.1.0, were played again under the lock's 4.2.0 (results/paper/reevaluated.json):
#: the replay fails on the bundle as it was before
MOVED = [("pusher", "ddpg", 0, "disturbance", [211, 417, 642, 1249]),
         ("pusher", "ddpg", 2, "mismatch", [267, 1321, 2233, 2403]),
         ("pusher", "mmddpg", 2, "disturbance", [97, 337, 483]),
         ("pusher", "pr_ddpg", 2, "mismatch", [1517, 2057, 2308])]


@pytest.mark.parametrize("env,algo,seed,protocol,rows",
                         [(*c, ROWS[c[3]]) for c in _cases()] + MOVED)
def test_published_episodes_replay(env, algo, seed, protocol, rows):
    got = rp.replay(BUNDLE, env, algo, seed, protocol, rows)
    published = got["cost" if protocol == "attack" else "discounted_cost"].to_numpy()
    diff = np.abs(got["replayed"].to_numpy() - published)
    assert diff.max() <= TOL, (
        f"{env}/{algo}/seed{seed} {protocol}: rows {rows} differ from the bundle "
        f"by {diff.tolist()} (the install is not requirements/lock.txt's?)")


def test_reevaluated_tables_record_the_lock():
    """The tables played again under the lock say so, with the lock's versions."""
    record = json.loads((BUNDLE / rp.REEVALUATED).read_text())
    lock = dict(line.split("==") for line in (ROOT / "requirements" / "lock.txt")
                .read_text().splitlines() if "==" in line and not line.startswith("#"))
    [entry] = [e for e in record["entries"] if e["env"] == "pusher"]
    assert set(entry["protocols"]) == {"disturbance", "mismatch"}
    for pkg in ("mujoco", "torch", "numpy", "gymnasium"):
        assert entry["versions"][pkg].split("+")[0] == lock[pkg], pkg
    assert len(entry["changes"]["disturbance"]["runs"]) == 50


def test_replay_refuses_what_it_cannot_play(tmp_path):
    with pytest.raises(ConfigError, match="trained attackers are not published"):
        rp.replay(BUNDLE, "reacher", "ddpg", 0, "attack", [200])  # an attacker row
    with pytest.raises(ConfigError, match=r"rows=\[5000\].*row positions in \[0, 2500\)"):
        rp.replay(BUNDLE, "pusher", "ddpg", 0, "mismatch", [5000])
    with pytest.raises(ConfigError, match="protocol='nominal'"):
        rp.replay(BUNDLE, "pusher", "ddpg", 0, "nominal", [0])


def test_a_table_not_of_the_seeding_scheme_is_refused(tmp_path):
    """A replay rebuilds each episode from the seeding scheme, not from the table: a
    published reset seed that the scheme does not give is an error, not a silent replay."""
    root = tmp_path / "paper"
    root.mkdir()
    shutil.copy(BUNDLE / "manifest.json", root / "manifest.json")
    src = BUNDLE / "runs" / "reacher" / "ddpg" / "seed0"
    dst = root / "runs" / "reacher" / "ddpg" / "seed0"
    shutil.copytree(src, dst)
    table = pd.read_parquet(dst / "disturbance_episodes.parquet")
    table.loc[1, "reset_seed"] += 1
    table.to_parquet(dst / "disturbance_episodes.parquet", index=False)
    with pytest.raises(ConfigError, match="reset_seed.*seeding scheme"):
        rp.replay(root, "reacher", "ddpg", 0, "disturbance", [0, 1])
    assert rp.replay(root, "reacher", "ddpg", 0, "disturbance", [0, 2])["replayed"].notna().all()


def test_a_reevaluated_runs_moves_are_counted_whole():
    """Each run played again adds its episodes, those that moved by more than 1e-6 and its
    largest move to its protocol's entry of reevaluated.json."""
    change = {"runs": [], "episodes": 0, "episodes_moved": 0, "max_abs_move": 0.0}
    assert rp._count_moves(change, "pusher/ddpg/seed0", np.array([0.0, 2e-6, 0.5])) == 2
    assert rp._count_moves(change, "pusher/ddpg/seed1", np.array([1e-7, 0.25])) == 1
    assert change == {"runs": ["pusher/ddpg/seed0", "pusher/ddpg/seed1"], "episodes": 5,
                      "episodes_moved": 3, "max_abs_move": 0.5}
