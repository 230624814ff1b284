"""Fingerprints of tiny training runs, for tests/test_bitwise.py.

Run as ``python bitwise_probe.py <conf dir> <work dir> <case> ...`` with whichever
``mmddpg_rl`` is first on ``PYTHONPATH`` (this checkout's, or a baseline commit's exported
copy). Each case trains through the public entry point (``mmddpg_rl.trainer.train``: env,
collector, exploration, warm-up, replay, updates, targets, the seed batch for ``seeds=``) and
prints one line ``<case> <sha256>`` over everything the run produced that must not move:
every tensor of each seed's final checkpoint state (networks, targets, optimiser, RNG), the
replay rows it holds, and every metric it logged except the wall-clock rate.

This file must keep working against the baseline commit's code, so it uses only what that
commit offers (``train``, the Hydra configs, the checkpoint files, MLflow).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("RL_WARNINGS", "0")

BUDGET = dict(total_steps=70, learning_starts=30, batch_size=16, buffer_size=1000,
              checkpoint_every=1000, log_every=10, progress="none", torch_threads=1)

#: case -> overrides. Defaults of every algorithm alone and as two seeds together, plus the
#: non-default update schedules.
CASES = {
    **{algo: [f"algo={algo}"] for algo in ("ddpg", "mmddpg", "rarl", "pr_ddpg", "nr_ddpg")},
    **{f"{algo}_seeds": [f"algo={algo}", "seeds=[0,1]"]
       for algo in ("ddpg", "mmddpg", "rarl", "pr_ddpg", "nr_ddpg")},
    "rarl_alternate": ["algo=rarl", "algo.alternate_every=2", "seed=3"],
    "nr_ddpg_delay": ["algo=nr_ddpg", "algo.user_steps_per_adversary_step=2", "seeds=[1,2]"],
    "mmddpg_floor_pusher": ["algo=mmddpg", "env=pusher", "algo.eps=1e-6", "algo.floor=0.1"],
}


def _tensors(value, prefix, out):
    import torch

    if isinstance(value, torch.Tensor):
        out.append((prefix, value))
    elif isinstance(value, dict):
        for key in sorted(value, key=str):
            _tensors(value[key], f"{prefix}/{key}", out)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _tensors(v, f"{prefix}/{i}", out)


def fingerprint(run_id: str, ckpt_root: Path, client) -> str:
    import torch

    h = hashlib.sha256()
    final = sorted((ckpt_root / run_id).glob("step_*"))[-1]
    state = torch.load(final / "state.pt", weights_only=True, map_location="cpu")
    leaves = []
    _tensors({k: v for k, v in state.items()}, "", leaves)
    for key, t in leaves:
        if key.endswith("/params"):  # optimiser param-group indices: bookkeeping
            continue
        h.update(key.encode())
        h.update(str(t.dtype).encode() + str(tuple(t.shape)).encode())
        h.update(t.detach().contiguous().cpu().numpy().tobytes())
    manifest = json.loads((final / "manifest.json").read_text())
    for name in sorted(manifest.get("files", manifest)):
        if name.startswith("buffer"):
            entry = manifest.get("files", manifest)[name]
            h.update(name.encode() + entry["sha256"].encode())
    run = client.get_run(run_id)
    for key in sorted(run.data.metrics):
        if key == "train/steps_per_second":
            continue
        for m in sorted(client.get_metric_history(run_id, key), key=lambda m: m.step):
            h.update(f"{key}@{m.step}={m.value!r}".encode())
    return h.hexdigest()


def main(conf_dir: str, work: str, cases: list[str]) -> None:
    from hydra import compose, initialize_config_dir
    from mlflow.tracking import MlflowClient

    from mmddpg_rl.trainer import train

    try:  # the registration's home since issue 34 item 2; the baseline commit has it in config
        from mmddpg_rl.config_store import register_configs
    except ImportError:
        from mmddpg_rl.config import register_configs

    work_dir = Path(work)
    work_dir.mkdir(parents=True, exist_ok=True)
    uri = f"sqlite:///{work_dir / 'mlflow.db'}"
    ckpt = work_dir / "ck"
    budget = [f"{k}={v}" for k, v in BUDGET.items()]
    import mmddpg_rl

    print("module", Path(mmddpg_rl.__file__).resolve().parent, flush=True)
    register_configs()
    client = MlflowClient(tracking_uri=uri)
    for case in cases:
        env = [] if any(o.startswith("env=") for o in CASES[case]) else ["env=reacher"]
        overrides = [*env, *CASES[case], *budget, f"mlflow.tracking_uri={uri}",
                     f"checkpoint_dir={ckpt}"]
        with initialize_config_dir(config_dir=conf_dir, version_base="1.3"):
            cfg = compose("train", overrides=overrides)
        run_ids = train(cfg, [o.split("=", 1)[0] for o in CASES[case]]).split(",")
        prints = [fingerprint(r, ckpt, client) for r in run_ids]
        print(case, hashlib.sha256("".join(prints).encode()).hexdigest(), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3:] or list(CASES))
