"""The import structure of rbench: no import cycles, imports only point down the layers,
and the core (``rbench/``) imports neither a back-end package (``adapters/``) nor a
back-end's library -- it reaches both only through the ``rbench.adapters`` entry points
(:mod:`rbench.plugins`).

Every module under ``rbench/`` and ``adapters/`` is read with :mod:`ast` (nothing is run):
every import statement counts, also one inside a function or under ``if TYPE_CHECKING``,
and relative imports are resolved.  ``from P import name`` is an import of the module
``P.name`` when that file exists, else of ``P`` itself.  A package's ``__init__`` is the
module named like the package; importing ``P.m`` does not count as importing ``P``'s
``__init__`` (so a package's face may hand on its modules' names).

:data:`LAYERS` is the layer table, lowest first: a module may import its own layer and the
layers below it, never one above; within a layer only the cycle check applies.  A new
module must be given its layer here (README "Layout" draws the same table).
"""
from __future__ import annotations

import ast
import functools
import graphlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rbench", "adapters")
#: the back-ends' libraries (``g2opy`` is the g2o wheel's module)
LIBRARIES = ("gtsam", "gtsam_unstable", "g2o", "g2opy", "pyceres")

#: (layer, its modules), lowest first.  A name ending in ``.*`` is a package with all its
#: modules; other names are one module each (``rbench`` is the package's own ``__init__``).
LAYERS: list[tuple[str, list[str]]] = [
    ("base", ["rbench", "rbench.choices", "rbench.errors", "rbench.output", "rbench.plugins"]),
    ("numerics", ["rbench.numerics.*"]),
    ("graph", ["rbench.graph.*"]),
    ("robust", ["rbench.robust.*"]),
    ("init", ["rbench.init.*"]),
    ("solve", ["rbench.solve.*"]),
    ("back-ends", ["adapters.*"]),
    ("run", ["rbench.run.*"]),
    ("services", ["rbench.sweep.*", "rbench.store", "rbench.report.*", "rbench.check.*"]),
    ("door", ["rbench.api"]),
    ("cli", ["rbench.cli.*"]),
]


# ------------------------------------------------------------------------------ the reader
def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@functools.cache
def modules() -> dict[str, Path]:
    """Every module of the two packages: ``{dotted name: file}``."""
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _ours(name: str, known) -> str | None:
    """The module of ``known`` that importing ``name`` runs last: ``name`` itself, else its
    longest prefix that is one (``rbench.graph.io.reader.load`` -> ``rbench.graph.io.reader``)."""
    parts = name.split(".")
    while parts and ".".join(parts) not in known:
        parts.pop()
    return ".".join(parts) or None


def _from_base(node: ast.ImportFrom, package: str) -> str:
    """The absolute module ``from BASE import ...`` names, relative imports resolved
    against ``package``."""
    if not node.level:
        return node.module
    up = package.split(".")[:len(package.split(".")) - node.level + 1]
    return ".".join(up + [node.module or ""]).strip(".")


def imports(source: str, module: str, is_package: bool, known) -> tuple[set[str], set[str]]:
    """``(the modules of known it imports, the top-level names of the others)`` of the
    code ``source`` of ``module`` (a package's ``__init__`` when ``is_package``)."""
    package = module if is_package else module.rpartition(".")[0]
    ours, others = set(), set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _from_base(node, package)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        for t in targets:
            found = _ours(t, known)
            if found:
                ours.add(found)
            else:
                others.add(t.split(".")[0])
    ours.discard(module)
    return ours, others


@functools.cache
def imports_of(module: str) -> tuple[set[str], set[str]]:
    path = modules()[module]
    return imports(path.read_text(encoding="utf-8"), module, path.name == "__init__.py",
                   modules())


def graph() -> dict[str, set[str]]:
    """``{module: the modules of ours it imports}``."""
    return {m: imports_of(m)[0] for m in modules()}


# ------------------------------------------------------------------------------ the rules
def layer_of(module: str) -> tuple[int, str] | None:
    """``(index, name)`` of the module's layer in :data:`LAYERS`; None when it has none.
    An exact name wins over a package pattern, a longer pattern over a shorter one."""
    best = None
    for i, (name, members) in enumerate(LAYERS):
        for pattern in members:
            if pattern == module:
                rank = (2, len(pattern))
            elif pattern.endswith(".*") and (module == pattern[:-2]
                                             or module.startswith(pattern[:-1])):
                rank = (1, len(pattern))
            else:
                continue
            if best is None or rank > best[0]:
                best = (rank, (i, name))
    return None if best is None else best[1]


def upward(g: dict[str, set[str]]) -> list[str]:
    """Every import of ``g`` from a lower layer to a higher one, as a sentence."""
    out = []
    for m, targets in sorted(g.items()):
        here = layer_of(m)
        for t in sorted(targets):
            there = layer_of(t)
            if here and there and there[0] > here[0]:
                out.append(f"{m} ({here[1]}) imports {t} ({there[1]}), a higher layer")
    return out


def cycle(g: dict[str, set[str]]) -> str | None:
    """One import cycle of ``g`` as ``a -> b -> a``, or None."""
    try:
        tuple(graphlib.TopologicalSorter(g).static_order())
    except graphlib.CycleError as exc:
        return " -> ".join(reversed(exc.args[1]))
    return None


# ------------------------------------------------------------------------------ the checks
def test_the_reader_sees_every_kind_of_import():
    """Module level, in a function, under ``if TYPE_CHECKING``, relative (``.``, ``..``),
    ``from package import module`` and a library's import: each one found."""
    known = {"rbench", "rbench.io", "rbench.io.reader", "rbench.errors", "rbench.kernels",
             "rbench.lie", "rbench.api", "rbench.sweep", "rbench.sweep.runner"}
    source = """
import os
import rbench.io.reader.load
from . import lie
from .. import api
from ..sweep import run_sweep
from .reader import load
from rbench import errors, __version__

def f():
    from rbench.kernels import make_kernel
    import gtsam.utils

if TYPE_CHECKING:
    from rbench.sweep.runner import Summary
"""
    ours, others = imports(source, "rbench.io.text", False, known)
    assert ours == {"rbench.io.reader", "rbench.io", "rbench.api", "rbench.sweep",
                    "rbench.errors", "rbench", "rbench.kernels", "rbench.sweep.runner"}
    assert others == {"os", "gtsam"}
    assert imports("from . import reader\nfrom .reader import x", "rbench.io", True,
                   known)[0] == {"rbench.io.reader"}
    assert "rbench.lie" not in ours          # ``from . import lie`` in rbench.io is rbench.io.lie
    assert imports("from .. import lie", "rbench.io.text", False, known)[0] == {"rbench.lie"}


def test_a_cycle_and_an_upward_import_are_named():
    assert cycle({"rbench.a": {"rbench.b"}, "rbench.b": {"rbench.a"}}) in (
        "rbench.a -> rbench.b -> rbench.a", "rbench.b -> rbench.a -> rbench.b")
    assert upward({"rbench.robust.gnc": {"rbench.solve.interface", "rbench.numerics.lie"}}) == [
        "rbench.robust.gnc (robust) imports rbench.solve.interface (solve), a higher layer"]


def test_every_module_has_a_layer():
    missing = [m for m in modules() if layer_of(m) is None]
    assert not missing, (f"{', '.join(missing)}: no layer; give each one in LAYERS of "
                         "tests/test_layers.py (and README 'Layout')")
    assert len(modules()) > 60                              # the walk found the tree


def test_no_import_cycles():
    found = cycle(graph())
    assert found is None, f"import cycle: {found}"


def test_imports_point_down_the_layers():
    up = upward(graph())
    assert not up, "imports must point down (tests/test_layers.py LAYERS):\n" + "\n".join(up)


def test_core_imports_no_backend_and_no_library():
    """rbench's core reaches back-ends through entry points only, and never imports their
    libraries, not even inside a function."""
    bad = []
    for m in sorted(m for m in modules() if m.split(".")[0] == "rbench"):
        ours, others = imports_of(m)
        bad += [f"{m} imports {t}" for t in sorted(ours) if t.split(".")[0] == "adapters"]
        bad += [f"{m} imports {t}" for t in sorted(others & set(LIBRARIES))]
    assert not bad, "\n".join(bad)


#: run first in a child process: every import of a back-end library fails, as on a machine
#: without them
_BLOCKER = f"""
import importlib, sys

class _NoBackendLibraries:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in {LIBRARIES!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked)", name=name)
        return None

sys.meta_path.insert(0, _NoBackendLibraries())
"""


def _child(code: str, *args: str) -> subprocess.CompletedProcess:
    """``code`` run after :data:`_BLOCKER` in a fresh interpreter, ``args`` its argv."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    return subprocess.run([sys.executable, "-c", _BLOCKER + code, *args], capture_output=True,
                          text=True, env=env, cwd=ROOT, timeout=300)


def _without_libraries(code: str) -> str:
    """``code`` run after :data:`_BLOCKER` in a fresh interpreter; its standard output."""
    r = _child(code)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def _cli_without_libraries(*args: str) -> subprocess.CompletedProcess:
    """``rbench ARGS`` (the console script's entry point) without the back-end libraries."""
    return _child("from rbench.cli import main\nmain(prog_name='rbench')", *args)


def test_every_core_module_imports_without_the_backend_libraries():
    core = sorted(m for m in modules() if m.split(".")[0] == "rbench")
    out = _without_libraries(f"""
for m in {core!r}:
    try:
        importlib.import_module(m)
    except Exception as exc:
        print(f"{{m}}: {{type(exc).__name__}}: {{exc}}")
print("\\n".join(f"loaded {{n}}" for n in sys.modules if n.partition(".")[0] in {LIBRARIES!r}))
""")
    assert out == "", out


def test_core_runs_without_the_backend_libraries():
    """Without the libraries a run on the NumPy engine still works, and a guess that needs
    one (``lago``, the GTSAM plugin's) is a one-line error saying why."""
    out = _without_libraries("""
from rbench import api
from rbench.errors import ConfigError
from rbench.init.strategies import InitSpec
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec

r = api.run(api.RunSpec(dataset="synthetic:manhattan2d?n=60&seed=1",
                        outliers=OutlierSpec(ratio=0.2, seed=1), method=MethodSpec.parse("gnc-tls"),
                        options=api.SolveOptions(initial="chordal")))
print(r.record.status, r.record.recall)
try:
    InitSpec.parse("lago")
except ConfigError as exc:
    print(exc)
""")
    assert len(out.splitlines()) == 2, out
    status, error = out.splitlines()
    assert status == "converged 1.0", out
    assert error.startswith("unknown initial guess 'lago'; choose from file, ") and \
        "plugins unavailable here: " in error and "gtsam (gtsam is not importable" in error, out


def test_cli_runs_without_the_backend_libraries():
    """Without the libraries ``rbench datasets list`` and a NumPy run work, and asking for a
    back-end whose library is missing is the one-line "unavailable" error, exit status 1."""
    listing = _cli_without_libraries("datasets", "list")
    assert listing.returncode == 0, listing.stderr
    assert "manhattan2d-1k" in listing.stdout
    run = _cli_without_libraries("run", "--adapter", "numpy", "--dataset", "manhattan2d-1k",
                                 "--method", "huber")
    assert run.returncode == 0, run.stderr
    assert "huber on numpy" in run.stdout and "status converged" in run.stdout, run.stdout
    for adapter, library in (("gtsam", "gtsam"), ("g2o", "g2opy")):
        r = _cli_without_libraries("run", "--adapter", adapter, "--method", "huber")
        assert r.returncode == 1, r.stderr
        assert r.stdout == "" and len(r.stderr.splitlines()) == 1, r.stderr
        assert r.stderr.startswith(f"rbench: error: --adapter '{adapter}' is unavailable: "), \
            r.stderr
        assert library in r.stderr, r.stderr


# ------------------------------------------------------------------------------ the door
#: what a module of the CLI may import of rbench besides ``rbench.cli.*``: the door, the
#: error and output helpers, the package itself (its ``__version__``) and the names its
#: options offer (``rbench.choices``: read before the door is opened, issue 23)
CLI_MAY_IMPORT = ("rbench", "rbench.api", "rbench.choices", "rbench.errors", "rbench.output")
#: what a benchmark script may import of rbench (back-end packages, ``adapters.*``, are
#: plugins beside rbench: an engine's micro-benchmark may time their parts)
BENCHMARKS_MAY_IMPORT = ("rbench.api", "rbench.errors")


def benchmark_scripts() -> dict[str, Path]:
    """``{benchmarks.NAME: file}`` for every script in ``benchmarks/``."""
    return {f"benchmarks.{p.stem}": p for p in sorted((ROOT / "benchmarks").glob("*.py"))}


def past_the_door(module: str, source: str, is_package: bool, allowed) -> list[str]:
    """The rbench modules ``source`` (of ``module``) imports that are neither ``allowed``
    nor ``rbench.cli.*`` when ``module`` is one of the CLI's, as sentences."""
    ours, _ = imports(source, module, is_package, modules())
    cli = module == "rbench.cli" or module.startswith("rbench.cli.")
    return [f"{module} imports {t}" for t in sorted(ours)
            if t.split(".")[0] == "rbench" and t not in allowed
            and not (cli and (t == "rbench.cli" or t.startswith("rbench.cli.")))]


def test_an_import_past_the_door_is_named():
    source = "from rbench import api, errors\nfrom rbench.graph import registry\n" \
             "from . import options\nimport adapters.numpy_irls.solver\n"
    assert past_the_door("rbench.cli.run", source, False, CLI_MAY_IMPORT) == [
        "rbench.cli.run imports rbench.graph.registry"]
    assert past_the_door("benchmarks.x", source, False, BENCHMARKS_MAY_IMPORT) == [
        "benchmarks.x imports rbench.graph.registry"]
    assert past_the_door("benchmarks.x", "from rbench.cli import options", False,
                         BENCHMARKS_MAY_IMPORT) == ["benchmarks.x imports rbench.cli.options"]


def test_the_cli_goes_through_the_door():
    """A command reaches rbench through :mod:`rbench.api` only (and the error and output
    helpers), so the door is the one place the CLI's needs are written."""
    cli = {m: p for m, p in modules().items() if m.split(".")[:2] == ["rbench", "cli"]}
    assert len(cli) > 10, sorted(cli)                 # the package, options, its commands
    bad = [b for m, p in sorted(cli.items())
           for b in past_the_door(m, p.read_text(encoding="utf-8"), p.name == "__init__.py",
                                  CLI_MAY_IMPORT)]
    assert not bad, ("the CLI imports only rbench.api (and errors, output, choices):\n"
                     + "\n".join(bad))


def test_the_benchmarks_go_through_the_door():
    scripts = benchmark_scripts()
    assert len(scripts) > 10, sorted(scripts)
    bad = [b for m, p in scripts.items()
           for b in past_the_door(m, p.read_text(encoding="utf-8"), False,
                                  BENCHMARKS_MAY_IMPORT)]
    assert not bad, "benchmarks import only rbench.api (and errors):\n" + "\n".join(bad)


# ------------------------------------------------------------------------------ private names
#: private names another module may still take, as (module, use): none (an entry must name
#: why; the test fails when one no longer occurs)
KNOWN_PRIVATE_USES: set[tuple[str, str]] = set()


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__") and len(name) > 1


def _defined_here(tree: ast.AST) -> set[str]:
    """Every name the module itself gives a binding: functions, classes, assigned names and
    assigned attributes (``self._x = ...``), import aliases."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            out.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            out.add(node.attr)
        elif isinstance(node, ast.alias):
            out.add((node.asname or node.name).split(".")[0])
    return out


def _root(node: ast.AST) -> str | None:
    """The name an expression such as ``a.b(c)[d].e`` starts from (``a``), or None."""
    while isinstance(node, (ast.Attribute, ast.Call, ast.Subscript)):
        node = node.func if isinstance(node, ast.Call) else node.value
    return node.id if isinstance(node, ast.Name) else None


def private_uses(source: str, module: str, is_package: bool, known) -> list[str]:
    """Where ``source`` (of ``module``) reaches another module's private name, as
    ``from X import _y`` (X one of ours, relative imports resolved) or ``E._y``: ``E``
    starts from a name bound by an import of ours, or from anything but ``self``/``cls``
    or a library's import while the module itself defines no ``_y``."""
    package = module if is_package else module.rpartition(".")[0]
    tree = ast.parse(source)
    ours_bound, library_bound, found = set(), set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                mine = a.name.split(".")[0] in PACKAGES
                (ours_bound if mine else library_bound).add(a.asname or a.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            base = _from_base(node, package)
            mine = bool(node.level) or base.split(".")[0] in PACKAGES
            for a in node.names:
                (ours_bound if mine else library_bound).add(a.asname or a.name)
                if mine and _private(a.name):
                    found.append(f"from {base} import {a.name}")
    here = _defined_here(tree)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            root = _root(node.value)
            if root in ("self", "cls") or root in library_bound:
                continue
            if root in ours_bound or node.attr not in here:
                found.append(f"{ast.unparse(node.value)}.{node.attr}")
    return found


def test_a_private_use_is_named():
    source = """
import os
import rbench.store
from rbench.report import tables
from .linearize import _se2_adjoint_inv, jacobians
from adapters.ceres_backend.adapter import CeresAdapter

class Box:
    def __init__(self):
        self._size = 1

    def same(self, other):
        return other._size == self._size and os._exit and self._other

def f(store, mp):
    return (tables._slug("x"), CeresAdapter._base_spec, store._conn, rbench.store._host(),
            mp.current_process()._config)
"""
    # not other._size (Box's own), os._exit (a library's), self._other
    assert sorted(private_uses(source, "adapters.numpy_irls.g2o_residual", False,
                               modules())) == [
        "CeresAdapter._base_spec", "from adapters.numpy_irls.linearize import _se2_adjoint_inv",
        "mp.current_process()._config", "rbench.store._host", "store._conn", "tables._slug"]


def test_no_module_takes_another_modules_private_names():
    """A name with a leading underscore is its module's own: rbench/, adapters/ and
    benchmarks/ never import one from, or read one off, another module."""
    files = {**modules(), **benchmark_scripts()}
    found = {(m, use) for m, p in sorted(files.items())
             for use in private_uses(p.read_text(encoding="utf-8"), m, p.name == "__init__.py",
                                     modules())}
    new = sorted(f"{m}: {use}" for m, use in found - KNOWN_PRIVATE_USES)
    assert not new, "another module's private name (make it public or keep it home):\n" + \
        "\n".join(new)
    gone = sorted(f"{m}: {use}" for m, use in KNOWN_PRIVATE_USES - found)
    assert not gone, "fixed, drop from KNOWN_PRIVATE_USES:\n" + "\n".join(gone)
