"""Import cycles and stage layering of trajopt, checked on the source with ``ast`` (lazy imports included).

    python benchmarks/check_import_cycles.py        # exit 1 on a cycle or a stage importing what it must not

Every ``import`` statement anywhere in a module (top level, in functions, under ``TYPE_CHECKING``) is an edge to the
project module it names (``from a.b import c`` naming a submodule: to ``a.b.c``; a package is its ``__init__``;
importing a submodule is no edge to its parent packages; in a module that calls ``importlib.import_module``, a
string naming a project module is an edge too). The graph spans ``trajopt``, ``motionfix``,
``data_formats`` and ``rl``; checked: no cycle through a module of ``trajopt`` (other cycles are printed as
notes: the ones in ``motionfix`` and ``data_formats`` are the application floor's and the readers' to break), and
the kinematic stage (``trajopt.kinematic``) and the dynamics stage
(``trajopt.dynamics`` and its modules) import neither each other nor the pipeline (``trajopt.pipeline``) nor the
package ``trajopt`` itself.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("trajopt", "motionfix", "data_formats", "rl")


def modules(root: Path = ROOT) -> dict[str, tuple[Path, bool]]:
    """Dotted name -> (file, is_package) of every module of :data:`PACKAGES`."""
    out = {}
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            parts = list(p.relative_to(root).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            out[".".join(parts[:-1] if is_pkg else parts)] = (p, is_pkg)
    return out


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the project modules it imports (rules in the module docstring)."""
    mods = modules(root)

    def resolve(name: str) -> str | None:
        parts = name.split(".")
        for i in range(len(parts), 0, -1):
            if ".".join(parts[:i]) in mods:
                return ".".join(parts[:i])
        return None

    edges = {}
    for mod, (path, is_pkg) in mods.items():
        package = mod if is_pkg else mod.rpartition(".")[0]
        targets = set()
        tree = ast.parse(path.read_text(encoding="utf-8"))
        if any(isinstance(n, ast.Attribute) and n.attr == "import_module" for n in ast.walk(tree)):
            # imports by name (importlib.import_module): every string naming a project module, or in a package's
            # __init__ one of its submodules, is an edge
            for n in ast.walk(tree):
                if isinstance(n, ast.Constant) and isinstance(n.value, str):
                    if "." in n.value and n.value in mods:
                        targets.add(n.value)
                    elif is_pkg and f"{mod}.{n.value}" in mods:
                        targets.add(f"{mod}.{n.value}")
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets.update(r for a in node.names if (r := resolve(a.name)))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                    full = ".".join(base + ([node.module] if node.module else []))
                else:
                    full = node.module
                for a in node.names:
                    sub = f"{full}.{a.name}"
                    r = sub if sub in mods else resolve(full)
                    if r:
                        targets.add(r)
        targets.discard(mod)
        edges[mod] = targets
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def stage_violations(edges: dict[str, set[str]]) -> list[str]:
    """Imports of a stage that reach the other stage, the pipeline or the package ``trajopt``."""
    def is_dyn(m):
        return m == "trajopt.dynamics" or m.startswith("trajopt.dynamics.")

    bad = []
    for mod, targets in sorted(edges.items()):
        if mod == "trajopt.kinematic" or is_dyn(mod):
            for t in sorted(targets):
                if t in ("trajopt", "trajopt.pipeline") or (mod == "trajopt.kinematic" and is_dyn(t)) or (
                        is_dyn(mod) and t == "trajopt.kinematic"):
                    bad.append(f"{mod} imports {t}")
    return bad


CHECKED = ("trajopt",)


def checked_cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The cycles through a module of :data:`CHECKED`."""
    return [c for c in cycles(edges) if any(m.split(".")[0] in CHECKED for m in c)]


def main() -> int:
    edges = import_graph()
    found = checked_cycles(edges)
    bad = stage_violations(edges)
    for c in cycles(edges):
        print(("cycle: " if c in found else "note, cycle outside trajopt: ") + " <-> ".join(c))
    for b in bad:
        print("stage: " + b)
    n = sum(m.startswith("trajopt") for m in edges)
    print(f"{len(edges)} modules ({n} in trajopt): {len(found)} cycle(s) through trajopt, "
          f"{len(bad)} stage violation(s)")
    return 1 if found or bad else 0


if __name__ == "__main__":
    sys.exit(main())
