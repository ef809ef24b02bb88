"""The package layers and the absence of import cycles, checked on the source (``ast``), lazy imports included.

Layers, from the bottom: the **core** (``motionfix``, except its application floor) imports nothing of the project
but itself; **data_formats** (the readers and writers) imports the core; **trajopt** and **rl** import the core and
data_formats, never each other; the **application floor** (``motionfix.app``: command line, batch, bench, and
``motionfix.__main__``) may import everything. Two sanctioned exceptions, each named here and nowhere else:

* ``motionfix.io`` -> ``data_formats``: ``motionfix.load`` / ``motionfix.save`` are the one facade into the readers;
* ``motionfix`` -> the modules of ``motionfix._APP_ALIASES`` (``motionfix.batch`` and ``motionfix.bench``, lazy
  aliases of the application floor's modules at the names users already call).

The import graph (:func:`import_graph`) has one node per module (a package is its ``__init__``) and an edge for every
``import`` statement anywhere in a module (top level, inside functions, under ``TYPE_CHECKING``), resolved like this:

* ``import a.b.c`` and ``from a.b.c import x`` are edges to ``a.b.c`` (or, ``from a.b import c`` naming a submodule,
  to ``a.b.c``); relative imports are resolved against the importing module's package;
* importing a submodule is *not* an edge to its parent packages' ``__init__`` (Python runs them first, but that
  is no dependency of the importer on them); only ``import a`` or ``from a import name`` (``name`` not a submodule)
  is an edge to the package ``a`` itself;
* lazy imports by name count: in a module that calls ``importlib.import_module``, every string literal giving a
  project module's dotted name (a table of lazily imported modules, such as ``data_formats.FORMATS``) and, in a
  package's ``__init__``, every string literal naming one of its submodules (PEP 562 lazy submodules such as
  ``motionfix._LAZY_SUBMODULES``, imported as ``f"{__name__}.{name}"``); and the values of ``motionfix._APP_ALIASES``.

Any cycle in this graph fails the test, lazy edges included. So a module that the package ``motionfix`` reaches,
lazily or not (every core module, and through the aliases the batch and bench modules and what they import),
imports the submodule it needs (``motionfix.io``, ``motionfix.motion``, ``motionfix._version``), never
``motionfix`` itself; likewise the readers never import ``data_formats`` itself.
"""
from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("data_formats", "motionfix", "trajopt", "rl")
APP_MODULES = ("motionfix.app", "motionfix.__main__")  # the application floor: these and their submodules

#: layer -> the layers it may import (besides its own)
ALLOWED = {
    "core": set(),
    "data_formats": {"core"},
    "trajopt": {"core", "data_formats"},
    "rl": {"core", "data_formats"},
    "app": {"core", "data_formats", "trajopt", "rl"},
}

# ---- the checker -------------------------------------------------------------------------------------------------
def project_modules(root: Path) -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is_package) of every module of :data:`PACKAGES` under ``root``."""
    out = {}
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            parts = list(p.relative_to(root).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            out[".".join(parts[:-1] if is_pkg else parts)] = (p, is_pkg)
    return out


def _app_aliases(tree: ast.Module) -> list[str]:
    """The values of a module-level ``_APP_ALIASES = {...}`` dict literal."""
    for node in tree.body:
        if (isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "_APP_ALIASES"
                                                 for t in node.targets) and isinstance(node.value, ast.Dict)):
            return [v.value for v in node.value.values if isinstance(v, ast.Constant)]
    return []


def import_graph(root: Path) -> tuple[dict[str, set[str]], set[tuple[str, str]]]:
    """``(edges, aliases)``: module -> the project modules it imports (rules in the module docstring), and the
    ``(motionfix, target)`` edges that come from ``motionfix._APP_ALIASES``."""
    mods = project_modules(root)

    def resolve(name: str) -> str | None:  # the deepest project module that ``name`` names or lies in
        parts = name.split(".")
        for i in range(len(parts), 0, -1):
            if ".".join(parts[:i]) in mods:
                return ".".join(parts[:i])
        return None

    edges: dict[str, set[str]] = {}
    aliases: set[tuple[str, str]] = set()
    for mod, (path, is_pkg) in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        package = mod if is_pkg else mod.rpartition(".")[0]
        targets: set[str] = set()
        lazy_by_name = False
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
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                  and node.func.attr == "import_module"):
                lazy_by_name = True
        if lazy_by_name:  # tables of lazily imported modules, by name (a package's also by submodule name)
            for n in ast.walk(tree):
                if isinstance(n, ast.Constant) and isinstance(n.value, str):
                    if "." in n.value and n.value in mods:  # a dotted name (a bare "motionfix" is a word)
                        targets.add(n.value)
                    elif is_pkg and f"{mod}.{n.value}" in mods:
                        targets.add(f"{mod}.{n.value}")
        if mod == "motionfix":
            for target in _app_aliases(tree):
                assert target in mods, f"motionfix._APP_ALIASES names {target!r}, which is not a module"
                targets.add(target)
                aliases.add((mod, target))
        targets.discard(mod)
        edges[mod] = targets
    return edges, aliases


def layer(mod: str) -> str:
    if any(mod == a or mod.startswith(a + ".") for a in APP_MODULES):
        return "app"
    top = mod.split(".")[0]
    return "core" if top == "motionfix" else top


def layer_violations(edges: dict[str, set[str]], aliases: set[tuple[str, str]]) -> list[str]:
    """One line per import that crosses the layers the wrong way (the two sanctioned exceptions aside)."""
    bad = []
    for mod, targets in sorted(edges.items()):
        for t in sorted(targets):
            a, b = layer(mod), layer(t)
            if a == b or b in ALLOWED[a]:
                continue
            if (mod, t) in aliases and b == "app":
                continue  # motionfix.batch / motionfix.bench: the lazy aliases
            if mod == "motionfix.io" and b == "data_formats":
                continue  # the load/save facade
            bad.append(f"{mod} ({a}) imports {t} ({b})")
    return bad


def import_cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    counter = 0
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return sorted(out)


# ---- the project -------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def graph():
    return import_graph(ROOT)


def test_layers(graph):
    edges, aliases = graph
    assert not layer_violations(edges, aliases), "\n".join(layer_violations(edges, aliases))
    assert {t for _, t in aliases} == {"motionfix.app.batch", "motionfix.app.bench"}


def test_no_import_cycles(graph):
    cycles = import_cycles(graph[0])
    assert not cycles, "import cycles (lazy imports included): " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_two_stages_stay_apart(graph):
    """The kinematic stage (``trajopt.kinematic``) and the dynamics stage (``trajopt.dynamics`` and its modules)
    import neither each other nor the pipeline above them (``trajopt.pipeline``) nor the package ``trajopt``."""
    edges, _ = graph
    kinematic = {"trajopt.kinematic"}
    dynamics = {m for m in edges if m == "trajopt.dynamics" or m.startswith("trajopt.dynamics.")}
    assert dynamics and {"trajopt.kinematic", "trajopt.dynamics"} <= edges["trajopt.pipeline"]  # the graph sees them
    for stage, other in ((kinematic, dynamics), (dynamics, kinematic)):
        for m in stage:
            bad = edges[m] & (other | {"trajopt.pipeline", "trajopt"})
            assert not bad, f"{m} imports {sorted(bad)}"


def test_only_the_app_floor_imports_trajopt_or_rl(graph):
    edges, _ = graph
    users = {m for m, ts in edges.items() if m.startswith("motionfix") and any(layer(t) in ("trajopt", "rl")
                                                                             for t in ts)}
    assert users and all(layer(m) == "app" for m in users), sorted(users)


# ---- the checker catches what it should --------------------------------------------------------------------------
def _copy_sources(dst: Path) -> None:
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, dst / pkg, ignore=lambda d, names: [n for n in names if not (
            n.endswith(".py") or (Path(d) / n).is_dir()) or n == "__pycache__"])


def test_checker_fails_when_core_imports_trajopt(tmp_path):
    _copy_sources(tmp_path)
    target = tmp_path / "motionfix" / "kinematics.py"
    target.write_text(target.read_text(encoding="utf-8") + textwrap.dedent("""

        def _lazy():
            from trajopt import pipeline  # a lazy import counts
            return pipeline
        """), encoding="utf-8")
    edges, aliases = import_graph(tmp_path)
    assert layer_violations(edges, aliases) == ["motionfix.kinematics (core) imports trajopt.pipeline (trajopt)"]


def test_checker_fails_on_other_crossings_and_cycles(tmp_path):
    for rel, text in {
        "motionfix/__init__.py": '_APP_ALIASES = {"batch": "motionfix.app.batch"}\n',
        "motionfix/a.py": "from . import b\n",
        "motionfix/b.py": "def f():\n    from motionfix.a import x\n",  # lazy: a <-> b
        "motionfix/c.py": "import importlib\nTABLE = ('motionfix.app.cli',)\nimportlib.import_module(TABLE[0])\n",
        "motionfix/app/__init__.py": "",
        "motionfix/app/batch.py": "import rl.env\nimport trajopt\n",
        "motionfix/app/cli.py": "",
        "data_formats/__init__.py": "from rl import env\n",
        "trajopt/__init__.py": "from rl import env\n",
        "rl/__init__.py": "",
        "rl/env.py": "from motionfix.a import y\n",
    }.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    edges, aliases = import_graph(tmp_path)
    assert aliases == {("motionfix", "motionfix.app.batch")}
    assert layer_violations(edges, aliases) == [
        "data_formats (data_formats) imports rl.env (rl)",
        "motionfix.c (core) imports motionfix.app.cli (app)",  # a lazy import by name
        "trajopt (trajopt) imports rl.env (rl)",
    ]
    assert import_cycles(edges) == [["motionfix.a", "motionfix.b"]]
    # importing a submodule is no edge to its package: rl.env -> motionfix.a, not -> motionfix
    assert edges["rl.env"] == {"motionfix.a"}


def test_the_app_floor_keeps_its_old_names():
    import motionfix as mf
    import motionfix.app.batch
    import motionfix.app.bench
    from motionfix import batch, bench

    assert mf.batch is batch is motionfix.app.batch and mf.bench is bench is motionfix.app.bench
    assert mf.batch.clean_many is motionfix.app.batch.clean_many and callable(mf.bench.bench)
    assert {"batch", "bench"} <= set(dir(mf))
    with pytest.raises(AttributeError, match="no attribute 'cli'"):
        mf.cli  # noqa: B018 - the command line is motionfix.app.cli (and ``python -m motionfix``)


# ---- the core stays light ----------------------------------------------------------------------------------------
def test_core_imports_without_torch_or_pybullet():
    code = textwrap.dedent("""
        import sys

        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("torch", "pybullet", "pybullet_data", "trajopt", "rl", "casadi"):
                    raise ImportError(f"blocked: {name}")
                return None

        sys.meta_path.insert(0, Block())
        import motionfix as mf
        from motionfix import metrics, contacts, report, centroidal, noise, baselines, options  # noqa: F401
        assert not any(m.split(".")[0] in ("torch", "pybullet", "trajopt", "rl") for m in sys.modules), sorted(
            m for m in sys.modules if m.split(".")[0] in ("torch", "pybullet", "trajopt", "rl"))
        print("ok")
        """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
