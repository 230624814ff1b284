"""The library's imports follow the layers of docs/design.md ("Where things live"): each
module imports only from its own layer or the layers below. Read from the source (ast), so
lazy imports inside functions count too, except where the table says otherwise."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import ROOT

LAYERS = [
    {"errors", "interrupts", "runtime", "progress"},
    {"envs", "models", "exploration"},
    {"config", "provenance", "tracking", "ui"},
    {"objectives"},
    {"algorithms"},
    {"seed_batch", "checkpoint", "resume", "run_set", "tracked_run"},
    {"trainer"},
    {"evaluation", "run_evaluation", "plots"},
    {"report", "bundle", "bundle_format", "claims", "calibration", "study", "ablation", "ablation_results",
     "sweeps", "requeue", "replay"},
]
#: Imports the table allows across layers, each with its reason.
ALLOWED = {
    ("config", "algorithms"),  # schemas and checks read from the registry, at call time
    ("checkpoint", "algorithms"),  # rebuilds a user policy from a checkpoint's config
    ("trainer", "run_evaluation"),  # evaluate_at_end
}
PACKAGE = ROOT / "mmddpg_rl"


def _layer(name: str) -> int:
    for i, layer in enumerate(LAYERS):
        if name in layer:
            return i
    raise AssertionError(f"mmddpg_rl.{name} is in no layer of docs/design.md")


def _imports(path: Path) -> set[str]:
    """Top-level mmddpg_rl modules this file imports (relative or absolute)."""
    rel = path.relative_to(PACKAGE).parts
    depth = len(rel) - 1  # package depth of this file
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(rel[:depth - node.level + 1]) if node.level <= depth else []
                parts = base + (node.module.split(".") if node.module else [])
                if not parts:  # "from . import x" at the top: x are modules
                    out |= {a.name for a in node.names}
                else:
                    out.add(parts[0])
            elif node.module and node.module.startswith("mmddpg_rl."):
                out.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            out |= {a.name.split(".")[1] for a in node.names if a.name.startswith("mmddpg_rl.")}
    return out


def test_every_module_imports_only_its_layer_or_below():
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).parts
        me = rel[0].removesuffix(".py")
        if me == "__init__":
            continue
        for other in _imports(path) - {me}:
            if _layer(other) > _layer(me) and (me, other) not in ALLOWED:
                bad.append(f"{'/'.join(rel)} imports {other}")
    assert not bad, bad
