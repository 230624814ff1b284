"""The library's imports follow the layers of docs/design.md ("Where things live"): each
module imports only from its own layer or the layers below, no import circle closes
anywhere (imports inside functions included: they hide a circle, they do not remove it), and
an import inside a function is one of an optional dependency. Read from the source (ast)."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import ROOT

LAYERS = [
    {"errors", "interrupts", "runtime", "progress", "files"},
    {"envs", "models", "exploration", "storage"},
    {"config", "provenance", "tracking", "ui"},
    {"objectives"},
    {"algorithms"},
    # above the registry: the train config's checks, and Hydra's store of every schema
    {"validation", "config_store"},
    {"seed_batch", "update", "checkpoint", "resume", "run_set", "tracked_run"},
    {"trainer"},
    {"evaluation", "run_evaluation", "plots"},
    # the floor under the study's tools: the tags a study puts on its runs, the bundle's reader
    {"run_tags", "bundle_format"},
    {"bundle_write", "report"},
    {"bundle", "calibration", "sb3_reference"},
    {"replay", "claims"},
    {"study", "sweeps", "requeue"},
    {"ablation", "ablation_results"},
]
#: Imports the table allows across layers, each with its reason.
ALLOWED = {
    ("checkpoint", "algorithms"),  # rebuilds a user policy from a checkpoint's config
    ("trainer", "run_evaluation"),  # evaluate_at_end
}
#: Circles tolerated for now: none (issue 34 item 2 put the schemas below the registry and
#: the registration and the checks above it). A new one fails the test.
KNOWN_CIRCLES: list[set[str]] = []
#: What may be imported inside a function: dependencies the project does not require.
OPTIONAL = {
    "platformdirs",  # the report's cache directory; ~/.cache without it
    "imageio", "PIL",  # videos (evaluation/video.py): not in the project's dependencies
    "stable_baselines3",  # the SB3 reference (sb3_reference.py): the test and bench extras only
    # MLflow's SQL store internals: the bundle's bulk import, log_batch where they differ
    "mlflow.store.tracking.dbmodels.models", "mlflow.store.tracking.sqlalchemy_store",
    "mlflow.store.artifact.artifact_repository_registry",
}
#: Modules whose imports inside functions are not yet moved up: video imports MuJoCo when it
#: renders, after the recipe has chosen MuJoCo's OpenGL back end (recipes/watch.py); the
#: check holds for every other module, new ones included.
NOT_YET = {"evaluation/video.py"}
PACKAGE = ROOT / "mmddpg_rl"


def _layer(name: str) -> int:
    for i, layer in enumerate(LAYERS):
        if name in layer:
            return i
    raise AssertionError(f"mmddpg_rl.{name} is in no layer of docs/design.md")


def _module(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _targets(path: Path, node: ast.AST) -> set[str]:
    """The library's modules an import statement loads: ``from pkg import name`` loads the
    submodule ``pkg.name`` where there is one, else ``pkg`` itself."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    elif node.level:
        package = _module(path).split(".")
        if path.name != "__init__.py":
            package = package[:-1]
        base = ".".join(package[:len(package) - node.level + 1] + [node.module or ""]).strip(".")
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                 for a in node.names]
    else:
        base = node.module or ""
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                 for a in node.names]
    out = set()
    for name in names:
        while name and name not in MODULES:  # mmddpg_rl.x.y.Name -> mmddpg_rl.x.y
            name = name.rpartition(".")[0]
        if name.startswith("mmddpg_rl"):
            out.add(name)
    return out


def _import_nodes(path: Path):
    """``(node, inside_a_function)`` for every import statement of the file."""
    tree = ast.parse(path.read_text())
    inside = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            inside |= {id(n) for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))}
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node, id(node) in inside


def _graph() -> dict[str, set[str]]:
    """Module -> the library's modules it imports, anywhere in the file."""
    return {name: set().union(*(_targets(path, n) for n, _ in _import_nodes(path))) - {name}
            for name, path in MODULES.items()}


def _top(module: str) -> str:
    return module.split(".")[1] if "." in module else module


def _circles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.add(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(comp)
    return out


def test_every_module_imports_only_its_layer_or_below():
    bad = []
    for name, others in _graph().items():
        me = _top(name)
        if me == "mmddpg_rl":
            continue
        for other in {_top(o) for o in others} - {me, "mmddpg_rl"}:
            if _layer(other) > _layer(me) and (me, other) not in ALLOWED:
                bad.append(f"{name} imports mmddpg_rl.{other}")
    assert not bad, bad


def test_no_import_circle():
    circles = [sorted(c) for c in _circles(_graph())
               if {_top(m) for m in c} not in KNOWN_CIRCLES]
    assert not circles, f"import circles (imports inside functions included): {circles}"


def test_the_check_finds_a_circle_hidden_in_a_function():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _circles(graph) == [{"a", "b", "c"}]


def test_imports_inside_functions_are_of_optional_dependencies():
    bad = []
    for path in MODULES.values():
        rel = path.relative_to(PACKAGE).as_posix()
        if rel in NOT_YET:
            continue
        for node, inside in _import_nodes(path):
            if not inside:
                continue
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else ["." * node.level + (node.module or "")])
            for name in names:
                if not any(name == o or name.startswith(o + ".") for o in OPTIONAL):
                    bad.append(f"{rel}:{node.lineno} imports {name} inside a function")
    assert not bad, bad


#: issue 34 item 4: a library function fits on a screen
MAX_FUNCTION_LINES = 60


def test_no_library_function_is_longer_than_a_screen():
    long = []
    for path in sorted((ROOT / "mmddpg_rl").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, long
