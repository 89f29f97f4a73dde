"""The package's layers, read from the source: no upward import, no stage importing another, no cycle.

cli -> wiring (pipeline, project, inits, clayreg, demo) -> stages (cleanup, stiffness, deform,
register, interpolate, export) -> foundation (mesh, io, geometry, closest, metrics, landmarks,
sparse, errors, fileio, progress, transforms, coarse, animation, threads).  Imports inside functions
count too (a lazy import is still a dependency).
"""
from __future__ import annotations

import ast
from pathlib import Path

import estopmotion

ROOT = Path(estopmotion.__file__).resolve().parent
CLI, WIRING, STAGE, FOUNDATION = 3, 2, 1, 0
LAYER = {
    "cli": CLI,
    # api: the top-level Python functions (estopmotion.register ...), which __init__ names lazily by string
    **dict.fromkeys(["pipeline", "project", "inits", "clayreg", "demo", "picker", "api", "blender"], WIRING),
    **dict.fromkeys(["cleanup", "deform", "register", "interpolate", "export", "analysis", "segment", "correspond"],
                    STAGE),
    # stiffness: the plasticine material model (4.49-4.59), an array-in kernel that imports only errors;
    # virtual clay and NRICP's local stiffness (Enhancement 2) both build on it, so it is foundation
    **dict.fromkeys(["mesh", "io", "validate", "geometry", "closest", "metrics", "landmarks", "sparse", "errors",
                     "fileio", "limits", "progress", "transforms", "coarse", "animation", "stiffness", "dense", "threads", "__init__",
                     "__version__"], FOUNDATION),
}
ALLOWED_STAGE_EDGES: set[tuple[str, str]] = set()


def _module_name(f: Path) -> str:
    parts = list(f.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(f: Path, *, top_level_only: bool = False) -> set[str]:
    mod = _module_name(f)
    pkg = mod if f.name == "__init__.py" else mod.rsplit(".", 1)[0]
    tree = ast.parse(f.read_text(encoding="utf-8"))
    nodes = tree.body if top_level_only else ast.walk(tree)
    out: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                m = ".".join(base + ([node.module] if node.module else []))
            else:
                m = node.module or ""
            out |= {f"{m}.{a.name}" for a in node.names} if node.module is None else {m}
    return {m for m in out if m == "estopmotion" or m.startswith("estopmotion.")}


def _top(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _sources() -> list[Path]:
    return sorted(p for p in ROOT.rglob("*.py") if "data" not in p.relative_to(ROOT).parts)


def test_every_module_has_a_layer():
    assert not sorted({_top(_module_name(f)) for f in _sources()} - set(LAYER))


def test_no_upward_import_and_no_stage_imports_another():
    bad = []
    for f in _sources():
        src = _top(_module_name(f))
        for target in _imports(f):
            dst = _top(target)
            if dst == src:
                continue
            if LAYER[dst] > LAYER[src]:
                bad.append(f"{_module_name(f)} imports {target} (upward)")
            elif LAYER[dst] == LAYER[src] == STAGE and (src, dst) not in ALLOWED_STAGE_EDGES:
                bad.append(f"{_module_name(f)} imports {target} (stage to stage: go through a table)")
    assert not bad, "\n".join(bad)


def test_no_import_cycle_at_module_level():
    names = {_module_name(f): f for f in _sources()}
    graph = {}
    for name, f in names.items():
        deps = set()
        for t in _imports(f, top_level_only=True):
            while t and t not in names:  # "estopmotion.mesh.Mesh" -> "estopmotion.mesh"
                t = t.rpartition(".")[0]
            if t and t != name:
                deps.add(t)
        graph[name] = deps
    state: dict[str, int] = {}

    def visit(n, stack):
        state[n] = 1
        for d in graph[n]:
            # a package's __init__ importing its own submodules is how packages work, not a cycle
            if d.startswith(n + "."):
                continue
            if state.get(d) == 1:
                raise AssertionError(" -> ".join(stack + [n, d]))
            if d not in state:
                visit(d, stack + [n])
        state[n] = 2

    for n in graph:
        if n not in state:
            visit(n, [])
