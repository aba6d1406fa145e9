"""The import rules of the package (README "Layout"): every arrow points down.

    core  <  glsm, fem  <  runner  <  compare  <  design  <  cli

A module imports only from its own layer or below; glsm and fem never import each other; the runner
reaches the solvers only through the registry's importlib name table (no static import of
``loopgel.glsm`` / ``loopgel.fem``); ``loopgel.cli`` is imported only by itself and
``loopgel/__main__.py``; the core and the gLSM never import dolfinx.  No two modules import each
other (directly or round a longer circle), even through an import inside a function.  An import
inside a function is allowed only with a comment on its line, or the line before, that says why it
is lazy (``# lazy: ...`` - start-up time or an optional dependency); the imports right below a
commented one in the same block share its comment.
"""

from __future__ import annotations

import ast
import shutil
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "loopgel"

# layer of each subpackage: an import may point to the same or a lower number only
LAYERS = {"core": 0, "glsm": 1, "fem": 1, "runner": 2, "compare": 3, "design": 4, "cli": 5}
SIBLINGS = {("glsm", "fem"), ("fem", "glsm")}  # the same layer, never each other
FEM_STACK = ("dolfinx", "basix", "ufl", "ffcx", "dolfinx_solver")  # petsc4py: the gLSM's optional linear solver
LAZY_WORDS = ("lazy",)  # the comment that justifies an import inside a function


@dataclass(frozen=True)
class Import:
    module: str  # the importing module (dotted)
    line: int
    target: str  # the imported module (dotted, resolved to a module file where it is one)
    in_function: bool
    justified: bool  # a "lazy" comment on the line or the line before (or the block's first line)


def module_name(path: Path, package: Path) -> str:
    rel = path.relative_to(package.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_module(dotted: str, package: Path) -> bool:
    base = package.parent.joinpath(*dotted.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _has_lazy_comment(text: str) -> bool:
    if "#" not in text:
        return False
    comment = text[text.index("#"):].lower()
    return any(w in comment for w in LAZY_WORDS)


def imports_of(path: Path, package: Path = PACKAGE) -> list[Import]:
    """Every import statement of ``path`` (those under ``if TYPE_CHECKING:`` left out)."""
    src = path.read_text()
    lines = src.splitlines()
    tree = ast.parse(src, str(path))
    mod = module_name(path, package)
    is_pkg = path.name == "__init__.py"
    out: list[Import] = []

    def visit(node: ast.AST, in_func: bool, prev_justified: dict) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            f = in_func or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                here = " ".join(lines[child.lineno - 1:child.end_lineno])
                before = lines[child.lineno - 2] if child.lineno >= 2 else ""
                ok = (_has_lazy_comment(here) or (before.strip().startswith("#") and _has_lazy_comment(before))
                      or prev_justified.get(child.lineno - 1, False))
                prev_justified[child.end_lineno] = ok
                for t in _targets(child, mod, is_pkg, package):
                    out.append(Import(mod, child.lineno, t, f, ok))
            visit(child, f, prev_justified)

    visit(tree, False, {})
    return out


def _targets(node: ast.Import | ast.ImportFrom, mod: str, is_pkg: bool, package: Path) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        parts = mod.split(".")
        keep = len(parts) - node.level + (1 if is_pkg else 0)
        base = ".".join(parts[:keep] + ([base] if base else []))
    out = []
    for a in node.names:
        sub = f"{base}.{a.name}"
        out.append(sub if _is_module(sub, package) else base)
    return out


def all_imports(package: Path = PACKAGE) -> list[Import]:
    return [imp for p in sorted(package.rglob("*.py")) for imp in imports_of(p, package)]


def _layer(dotted: str, top: str) -> str | None:
    """The subpackage of ``dotted`` (None: the top package itself, its __main__ or outside it)."""
    parts = dotted.split(".")
    if parts[0] != top or len(parts) < 2:
        return None
    return parts[1] if parts[1] in LAYERS else None


def violations(package: Path = PACKAGE) -> list[str]:
    """Every broken import rule of ``package``, one line each (empty: all arrows point down)."""
    top = package.name
    imps = all_imports(package)
    bad: list[str] = []
    for imp in imps:
        where = f"{imp.module}:{imp.line} imports {imp.target}"
        src, dst = _layer(imp.module, top), _layer(imp.target, top)
        if imp.in_function and not imp.justified:
            bad.append(f"{imp.module}:{imp.line}: an import inside a function without a '# lazy: why' comment")
        if dst == "cli" and src != "cli" and imp.module != f"{top}.__main__":
            bad.append(f"{where}: only {top}/__main__.py imports the command line")
        if imp.target.split(".")[0] in FEM_STACK and src in ("core", "glsm", None) and imp.module != f"{top}.__main__":
            bad.append(f"{where}: only the FEM (and the layers above the solvers) import dolfinx")
        if src is None:
            continue
        if src == "runner" and dst in ("glsm", "fem"):
            bad.append(f"{where}: the runner reaches the solvers only through the registry's name table")
        elif dst is not None and ((src, dst) in SIBLINGS or LAYERS[dst] > LAYERS[src]):
            bad.append(f"{where}: an upward import ({src} is below {dst})" if (src, dst) not in SIBLINGS
                       else f"{where}: glsm and fem never import each other")
        elif dst is None and imp.target.split(".")[0] == top and imp.target != top:
            bad.append(f"{where}: {top}/__main__.py is imported by nobody")
    bad = list(dict.fromkeys(bad))  # one line per statement, not per imported name
    bad += [f"import circle: {' -> '.join(c)}" for c in circles(imps, top)]
    return bad


def circles(imps: list[Import], top: str) -> list[list[str]]:
    """Circles of module imports inside the package (one per strongly connected component)."""
    graph: dict[str, set[str]] = {}
    for imp in imps:
        if imp.target.startswith(top + ".") and imp.target != imp.module and not imp.module.startswith(
                imp.target + "."):  # a package's own __init__ is run before its modules: not a circle
            graph.setdefault(imp.module, set()).add(imp.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:  # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strong(w)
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
                out.append(sorted(comp) + [sorted(comp)[0]])

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def test_every_arrow_points_down():
    bad = violations()
    assert not bad, f"{len(bad)} broken import rules:\n" + "\n".join(bad)


def _copy(tmp_path: Path) -> Path:
    dst = tmp_path / "loopgel"
    shutil.copytree(PACKAGE, dst, ignore=shutil.ignore_patterns("__pycache__", "*.toml"))
    return dst


def _plant(pkg: Path, rel: str, line: str) -> None:
    p = pkg / rel
    p.write_text(p.read_text() + "\n" + line + "\n")


def test_rule_fails_on_a_planted_upward_import(tmp_path):
    """The rule itself: each kind of broken arrow, planted in a copy of the package, is caught."""
    plants = {
        ("core/params.py", "from loopgel.runner.registry import solve"): "upward import",
        ("glsm/api.py", "import loopgel.fem.api"): "never import each other",
        ("fem/mesh.py", "from loopgel.glsm.model import InvalidState"): "never import each other",
        ("runner/run.py", "from loopgel.fem import jitcache"): "only through the registry",
        ("compare/metrics.py", "from loopgel.design.spec import DesignError"): "upward import",
        ("design/filter.py", "from loopgel.cli.main import entry"): "imports the command line",
        ("core/scene.py", "import dolfinx"): "import dolfinx",
        ("core/params.py", "def f():\n    import json\n    return json"): "inside a function",
        ("glsm/element.py", "from loopgel.glsm.api import NAME"): "import circle",
    }
    for k, ((rel, line), expect) in enumerate(plants.items()):
        pkg = _copy(tmp_path / str(k))
        assert not violations(pkg), "the copy is clean before the plant"
        _plant(pkg, rel, line)
        bad = violations(pkg)
        assert any(expect in b for b in bad), (rel, line, bad)


def test_rule_accepts_what_is_allowed(tmp_path):
    """Downward imports, same-layer ones and a commented lazy import pass."""
    pkg = _copy(tmp_path)
    _plant(pkg, "design/filter.py", "from loopgel.compare.metrics import shape_metrics  # noqa")
    _plant(pkg, "compare/metrics.py", "from loopgel.runner.registry import solver")
    _plant(pkg, "fem/mesh.py", "def f():\n    # lazy: optional dependency\n    import pyvista\n    import vtk\n"
           "    return pyvista, vtk")
    _plant(pkg, "core/params.py", "def g():\n    import json  # lazy: start-up time\n    return json")
    assert not violations(pkg)
