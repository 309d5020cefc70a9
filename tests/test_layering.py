"""The packages' layers have no back-edges, and no package imports another's private names.

The import graph is read from the source with :mod:`ast` (every import statement, those inside
functions and ``TYPE_CHECKING`` blocks included, relative imports resolved, and
``importlib.import_module`` of a literal name), then reduced to sub-packages of
``hdrive_hil`` (``hdrive_hil.control.tuning`` -> ``control``).  The rules:

* a sub-package imports only its own layer or lower ones (:data:`LAYERS`, bottom first);
  within one layer, the graph of its sub-packages has no cycle;
* the root package ``hdrive_hil`` is the public API above every layer (it may import any of
  them); below it, only its metadata (:data:`ROOT_METADATA`) may be imported from it;
* ``firmware_mock`` imports ``hdrive_hil``'s layers up to the loop's, and ``hdrive_hil``
  never imports ``firmware_mock``;
* nothing imports a private name (a module or attribute starting with ``_``) of another
  sub-package.
"""

from __future__ import annotations

import ast
import itertools
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "hdrive_hil"
MOCK = "firmware_mock"

#: The layers of ``hdrive_hil``'s sub-packages (and top-level modules), bottom first.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "plotting", "protocol", "transport", "model"),
    ("link", "control", "observer"),
    ("loop", "config", "options"),
    ("identify", "campaign", "demo", "testing"),
    ("cli", "api"),
)
#: The root package's name in the graph: the API, above every layer.
ROOT = "(root)"
#: What any module may import from the root package (not its API: that would be an edge up).
ROOT_METADATA = frozenset({"__version__"})
#: The highest layer ``firmware_mock`` may import.
MOCK_TOP_LAYER = "loop"

LAYER_OF: dict[str, int] = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}
LAYER_OF[ROOT] = len(LAYERS)
LAYER_OF[MOCK] = LAYER_OF[MOCK_TOP_LAYER]


@dataclass(frozen=True)
class Edge:
    """One imported name: ``importer`` (a module) imports ``name`` from module ``imported``
    (``name`` is None for ``import imported``) at ``where`` (``path:line``)."""

    importer: str
    imported: str
    name: str | None
    where: str

    def __str__(self) -> str:
        target = self.imported if self.name is None else f"{self.imported}.{self.name}"
        return f"{self.where}: {self.importer} -> {target}"


def unit(module: str) -> str | None:
    """The sub-package (or top-level module) of ``hdrive_hil`` a module belongs to,
    ``firmware_mock`` for the mock's modules, None for any other package."""
    parts = module.split(".")
    if parts[0] == MOCK:
        return MOCK
    if parts[0] != PACKAGE:
        return None
    return parts[1] if len(parts) > 1 else ROOT


def _is_private(part: str) -> bool:
    return part.startswith("_") and not (part.startswith("__") and part.endswith("__"))


def module_edges(source: str, module: str, where: str, is_package: bool = False) -> list[Edge]:
    """Every import of ``source`` (the text of ``module``; ``where`` names its file)."""
    edges: list[Edge] = []
    package = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        at = f"{where}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import):
            edges.extend(Edge(module, alias.name, None, at) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            edges.extend(Edge(module, target, alias.name, at) for alias in node.names)
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            arg = node.args[0]
            literal = isinstance(arg, ast.Constant) and isinstance(arg.value, str)
            if name in ("import_module", "__import__") and literal:
                edges.append(Edge(module, arg.value, None, at))
    return edges


def tree_edges(root: Path = REPO) -> list[Edge]:
    """The imports of every module of ``hdrive_hil`` and ``firmware_mock`` under ``root``."""
    edges: list[Edge] = []
    for top in (PACKAGE, MOCK):
        for path in sorted((root / top).rglob("*.py")):
            rel = path.relative_to(root)
            parts = list(rel.with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            module = ".".join(parts[:-1] if is_package else parts)
            edges += module_edges(path.read_text(encoding="utf-8"), module, str(rel), is_package)
    return edges


def _cross(edges: Iterable[Edge]) -> Iterator[tuple[Edge, str, str]]:
    """The edges between two different units of the two packages, with those units."""
    for edge in edges:
        src, dst = unit(edge.importer), unit(edge.imported)
        if src is not None and dst is not None and src != dst:
            yield edge, src, dst


def layer_violations(edges: Iterable[Edge]) -> list[str]:
    """Every edge that goes up a layer, into or out of the mock where it may not, or closes a
    cycle between units of one layer; one line per edge."""
    out: list[str] = []
    within: dict[tuple[str, str], Edge] = {}
    for edge, src, dst in _cross(edges):
        if dst == MOCK:
            out.append(f"{edge} ({PACKAGE} never imports {MOCK})")
            continue
        if dst == ROOT:
            if edge.name is not None and edge.name in ROOT_METADATA:
                continue
            if src != ROOT:
                out.append(f"{edge} (only {sorted(ROOT_METADATA)} of the root package)")
            continue
        if src == ROOT:
            continue  # the public API may import any layer
        for name in (src, dst):
            if name not in LAYER_OF:
                out.append(f"{edge} ({name!r} is in no layer: add it to LAYERS)")
        if src not in LAYER_OF or dst not in LAYER_OF:
            continue
        if LAYER_OF[dst] > LAYER_OF[src]:
            what = f"{MOCK} imports no higher than {MOCK_TOP_LAYER}" if src == MOCK else "upward"
            out.append(f"{edge} ({src} -> {dst}: {what})")
        elif LAYER_OF[dst] == LAYER_OF[src] and src != MOCK:
            within.setdefault((src, dst), edge)
    out += _cycles(within)
    return out


def _cycles(within: dict[tuple[str, str], Edge]) -> list[str]:
    """One line per edge on a cycle of the unit graph ``within`` (its edges are in one layer)."""
    graph: dict[str, set[str]] = {}
    for src, dst in within:
        graph.setdefault(src, set()).add(dst)

    def reaches(a: str, b: str) -> bool:
        seen, todo = set(), [a]
        while todo:
            node = todo.pop()
            if node == b:
                return True
            if node not in seen:
                seen.add(node)
                todo.extend(graph.get(node, ()))
        return False

    return [
        f"{edge} ({src} -> {dst}: a cycle within layer {LAYER_OF[src]})"
        for (src, dst), edge in sorted(within.items())
        if reaches(dst, src)
    ]


def private_violations(edges: Iterable[Edge]) -> list[str]:
    """Every import of a private module or name of another unit; one line per edge."""
    out = []
    for edge, _src, _dst in _cross(edges):
        parts = edge.imported.split(".")[1:] + ([edge.name] if edge.name else [])
        private = [p for p in parts if _is_private(p)]
        if private:
            out.append(f"{edge} (private {private[0]!r} of another package)")
    return out


def _report(lines: list[str]) -> str:
    return "\n".join(["", *lines])


def test_layers_have_no_back_edges() -> None:
    problems = layer_violations(tree_edges())
    assert not problems, _report(problems)


def test_no_private_names_of_another_package() -> None:
    problems = private_violations(tree_edges())
    assert not problems, _report(problems)


def test_every_unit_is_in_a_layer() -> None:
    units = {unit(e.importer) for e in tree_edges()} - {ROOT, MOCK, None}
    assert units <= set(LAYER_OF), sorted(units - set(LAYER_OF))
    layered = list(itertools.chain.from_iterable(LAYERS))
    assert len(layered) == len(set(layered))


# -- the checker itself, on synthetic edges --------------------------------------------------


def _edges(source: str, module: str = "hdrive_hil.control.x", package: bool = False) -> list[Edge]:
    return module_edges(source, module, "synthetic.py", package)


@pytest.mark.parametrize(
    ("module", "source", "reason"),
    [
        ("hdrive_hil.control.x", "def f():\n    from hdrive_hil.loop.record import R\n", "upward"),
        ("hdrive_hil.control.x", "from ..loop import record\n", "upward"),
        ("hdrive_hil.model.x", "import hdrive_hil.cli\n", "upward"),
        ("hdrive_hil.loop.x", "import importlib\nimportlib.import_module('hdrive_hil.cli')", "up"),
        ("hdrive_hil.loop.x", "from hdrive_hil import run\n", "root package"),
        ("hdrive_hil.loop.x", "import firmware_mock.drive\n", "never imports"),
        ("firmware_mock.x", "from hdrive_hil.cli import main\n", "no higher than loop"),
        ("firmware_mock.x", "from hdrive_hil.demo.run import run_demo\n", "no higher than"),
        ("hdrive_hil.newpkg.x", "from hdrive_hil.errors import E\n", "in no layer"),
    ],
)
def test_checker_reports_a_bad_edge(module: str, source: str, reason: str) -> None:
    (line,) = layer_violations(_edges(source, module))
    assert line.startswith("synthetic.py:") and reason in line, line
    assert f"{module} -> " in line


def test_checker_reports_a_cycle_within_a_layer_and_allows_a_chain() -> None:
    chain = _edges("from hdrive_hil.observer import O\n")
    assert layer_violations(chain) == []
    back = _edges("from hdrive_hil.control import C\n", "hdrive_hil.observer.y")
    lines = layer_violations(chain + back)
    assert len(lines) == 2 and all("a cycle within layer 1" in line for line in lines), lines


def test_checker_allows_down_edges_the_api_and_metadata() -> None:
    assert layer_violations(_edges("from ..model import params\n", "hdrive_hil.loop.x")) == []
    assert layer_violations(_edges("from hdrive_hil import __version__\n")) == []
    api = _edges("from hdrive_hil.cli import main\n", "hdrive_hil", package=True)
    assert layer_violations(api) == []
    mock = _edges("from hdrive_hil.loop.record import R\n", "firmware_mock.x")
    assert layer_violations(mock) == []


def test_checker_reports_private_names_of_another_package_only() -> None:
    (line,) = private_violations(_edges("from hdrive_hil.model import _equations as eq\n"))
    assert "synthetic.py:1: hdrive_hil.control.x -> hdrive_hil.model._equations" in line
    (line,) = private_violations(_edges("import hdrive_hil.cli._common\n", "firmware_mock.x"))
    assert "'_common'" in line
    own = _edges("from hdrive_hil.control.strategies import _clamp\n")
    assert private_violations(own) == []
