"""The package's shape: module and function sizes, and which layer may import which.

Sizes count statements (every statement, nested ones included), not physical lines: a
formatter that wraps a long call over five lines changes nothing, so no module is ever
split to fit a cap. The layers and their rule are drawn in docs/architecture.md; keep the
two in step.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fpev_can"

#: Statements of a module (about 700-900 formatted lines) and of a function (about 80).
MAX_MODULE_STATEMENTS = 500
MAX_FUNCTION_STATEMENTS = 60

#: Modules allowed past MAX_MODULE_STATEMENTS: path under fpev_can/ -> why (generated or
#: tabular code only).
LONG_MODULES: dict[str, str] = {}

#: Functions allowed past MAX_FUNCTION_STATEMENTS: "path:qualname" -> why (generated or
#: tabular code only).
LONG_FUNCTIONS: dict[str, str] = {}

#: Layer of each top-level module or package of fpev_can, lowest first. A module may
#: import from its own layer and the layers listed in MAY_IMPORT for it, nothing else.
LAYERS: dict[str, str] = {
    "__init__": "foundation",
    "errors": "foundation",
    "config": "foundation",
    "dataclass_build": "foundation",
    "config_reference": "foundation",
    "jsonio": "foundation",
    "compiled": "foundation",
    "inputfiles": "foundation",
    "physics": "core",
    "estimation": "core",
    "control": "core",
    "core": "core",
    "canbus": "protocol",
    "safety": "protocol",
    # the vehicle-profile module of issue 13 (name not settled when this was written)
    "profile": "protocol",
    "vehicles": "protocol",
    "logio": "io",
    "report": "io",
    "nodes": "nodes",
    "sim": "runs",
    "replay": "runs",
    "bench": "runs",
    "executors": "runs",
    "monitor": "runs",
    "studies": "studies",
    "commands": "commands",
    "cli": "commands",
    "__main__": "commands",
}

MAY_IMPORT: dict[str, set[str]] = {
    "foundation": set(),
    "core": {"foundation"},
    "protocol": {"foundation"},
    "io": {"foundation"},
    "nodes": {"foundation", "core", "protocol", "io"},
    "runs": {"foundation", "core", "protocol", "io", "nodes"},
    "studies": {"foundation", "core", "protocol", "io", "nodes", "runs"},
    "commands": {"foundation", "core", "protocol", "io", "nodes", "runs", "studies"},
}

#: Imports that break the layer rule on purpose: (importer module, imported module) -> why.
LAYER_EXCEPTIONS: dict[tuple[str, str], str] = {
    (
        "fpev_can.nodes.vehicle",
        "fpev_can.sim.scenario",
    ): "the simulated vehicle node plays the driver scenario; DriverProfile is pure "
    "(imports only config) and may move below nodes/ once the vehicle node settles",
}


def package_modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def relative(path: Path) -> str:
    return path.relative_to(PACKAGE).as_posix()


def module_name(path: Path) -> str:
    """Dotted name of a file under fpev_can/ (a package's own file ends in ``.__init__``)."""
    return ".".join(("fpev_can", *path.relative_to(PACKAGE).with_suffix("").parts))


def statements(node: ast.AST) -> int:
    """Statements in ``node``'s body, nested ones included (``node`` itself not counted)."""
    return sum(isinstance(n, ast.stmt) for n in ast.walk(node)) - isinstance(node, ast.stmt)


def function_lengths(source: str) -> dict[str, int]:
    """Statements of every function and method in ``source`` (its body, nested functions
    included), by qualified name (``Class.method``, ``outer.inner``)."""
    lengths: dict[str, int] = {}

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = prefix + child.name
                if not isinstance(child, ast.ClassDef):
                    lengths[name] = statements(child)
                visit(child, name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return lengths


def imported_modules(source: str, importer: str) -> set[str]:
    """Every fpev_can module ``source`` (the file of module ``importer``) imports, at top
    level or inside functions; ``from fpev_can.x import y`` counts as importing
    ``fpev_can.x.y`` when y is a module, else ``fpev_can.x``."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "fpev_can")
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: against the package that holds the importer
                package = importer.split(".")[: -node.level]
                module = ".".join([*package, node.module] if node.module else package)
            else:
                module = node.module or ""
            if module.split(".")[0] != "fpev_can":
                continue
            folder = PACKAGE.joinpath(*module.split(".")[1:])
            for alias in node.names:
                is_module = (folder / alias.name).is_dir() or (
                    folder / f"{alias.name}.py"
                ).is_file()
                found.add(f"{module}.{alias.name}" if is_module else module)
    return found


def layer_of(module: str) -> str:
    """The layer of a dotted fpev_can module name (KeyError for an unassigned one)."""
    parts = module.split(".")
    return LAYERS[parts[1] if len(parts) > 1 else "__init__"]


def test_function_lengths_count_statements_of_methods_and_nested_functions() -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(80))
    source = (
        f"def top():\n{body}\n\n\nclass A:\n    def m(self):\n        def inner():\n"
        "            return 1\n        return inner\n"
    )
    assert function_lengths(source) == {"top": 80, "A.m": 3, "A.m.inner": 1}


def test_statements_ignore_how_a_call_is_wrapped() -> None:
    one_line = "def f():\n    g(1, 2, 3)\n"
    wrapped = "def f():\n    g(\n        1,\n        2,\n        3,\n    )\n"
    assert function_lengths(one_line) == function_lengths(wrapped) == {"f": 1}


def test_imported_modules_sees_lazy_relative_and_package_imports() -> None:
    source = (
        "import os\nfrom fpev_can import __version__, config\nfrom . import rx\n"
        "def f():\n    from fpev_can.nodes.station import ControllerStation\n"
    )
    assert imported_modules(source, "fpev_can.canbus.bus") == {
        "fpev_can",
        "fpev_can.config",
        "fpev_can.canbus.rx",
        "fpev_can.nodes.station",
    }


def test_no_module_past_the_statement_limit() -> None:
    over = {
        relative(p): n
        for p in package_modules()
        if (n := statements(ast.parse(p.read_text(encoding="utf-8")))) > MAX_MODULE_STATEMENTS
    }
    unexplained = {m: n for m, n in over.items() if m not in LONG_MODULES}
    assert not unexplained, (
        f"modules over {MAX_MODULE_STATEMENTS} statements: {unexplained}; move a part "
        "that stands on its own into a module of its own, or allow-list generated or "
        "tabular code with its reason"
    )
    stale = sorted(set(LONG_MODULES) - set(over))
    assert not stale, f"allow-listed but no longer over the limit (remove them): {stale}"


def test_no_function_past_the_statement_limit() -> None:
    over = {
        f"{relative(p)}:{name}": n
        for p in package_modules()
        for name, n in function_lengths(p.read_text(encoding="utf-8")).items()
        if n > MAX_FUNCTION_STATEMENTS
    }
    unexplained = {f: n for f, n in over.items() if f not in LONG_FUNCTIONS}
    assert not unexplained, (
        f"functions over {MAX_FUNCTION_STATEMENTS} statements: {unexplained}; "
        "split them, or allow-list generated or tabular code with "
        "its reason"
    )
    stale = sorted(set(LONG_FUNCTIONS) - set(over))
    assert not stale, f"allow-listed but no longer over the limit (remove them): {stale}"


def module_file_name(module: str) -> str:
    """The :func:`module_name` of the file that defines dotted ``module`` (a package's is
    its ``__init__``)."""
    is_package = PACKAGE.joinpath(*module.split(".")[1:]).is_dir()
    return f"{module}.__init__" if is_package else module


def import_graph() -> dict[str, set[str]]:
    """Each module of the package and the package modules it imports: at top level, in
    functions and under ``TYPE_CHECKING`` alike (a type-only import ties two modules as
    much as any other)."""
    return {
        module_name(p): {
            module_file_name(m)
            for m in imported_modules(p.read_text(encoding="utf-8"), module_name(p))
        }
        for p in package_modules()
    }


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The modules of each import cycle in ``graph`` (its strongly connected components
    of more than one module, or a module importing itself), each sorted."""
    order: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm
        order[v] = low[v] = len(order)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in graph:
                continue
            if w not in order:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], order[w])
        if low[v] == order[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph[v]:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in order:
            visit(v)
    return sorted(cycles)


def test_import_cycles_finds_long_short_and_self_cycles() -> None:
    graph = {
        "a": {"b"},
        "b": {"c"},
        "c": {"a", "d"},
        "d": {"e"},
        "e": {"d"},
        "f": {"f"},
        "g": {"a", "outside"},
    }
    assert import_cycles(graph) == [["a", "b", "c"], ["d", "e"], ["f"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_type_only_imports_count_and_a_package_is_its_init() -> None:
    source = (
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
        "    from fpev_can.vehicles.protocol import Protocol\n"
    )
    assert imported_modules(source, "fpev_can.canbus.rx") == {"fpev_can.vehicles.protocol"}
    assert module_file_name("fpev_can.canbus") == "fpev_can.canbus.__init__"
    assert module_file_name("fpev_can.canbus.rx") == "fpev_can.canbus.rx"
    assert set(import_graph()) == {module_name(p) for p in package_modules()}


def test_no_import_cycles() -> None:
    cycles = import_cycles(import_graph())
    assert not cycles, (
        f"import cycles: {cycles}; a cycle is usually one module split in two: merge "
        "them, or move what both need into a module of its own"
    )


def test_every_package_has_a_layer() -> None:
    top = {p.relative_to(PACKAGE).parts[0].removesuffix(".py") for p in package_modules()}
    missing = sorted(top - set(LAYERS))
    assert not missing, (
        f"{missing}: give each a layer in LAYERS (tests/test_layout.py) and in docs/architecture.md"
    )


@pytest.mark.parametrize("path", package_modules(), ids=relative)
def test_imports_follow_the_layers(path: Path) -> None:
    importer = module_name(path)
    own = layer_of(importer)
    allowed = MAY_IMPORT[own] | {own}
    wrong = sorted(
        m
        for m in imported_modules(path.read_text(encoding="utf-8"), importer)
        if layer_of(m) not in allowed and (importer, m) not in LAYER_EXCEPTIONS
    )
    assert not wrong, (
        f"{importer} ({own} layer) imports {wrong}, above its layer; "
        f"{own} may import {sorted(allowed)}"
    )


def test_layer_exceptions_are_still_needed() -> None:
    for importer, imported in LAYER_EXCEPTIONS:
        path = PACKAGE.joinpath(*importer.split(".")[1:]).with_suffix(".py")
        assert imported in imported_modules(path.read_text(encoding="utf-8"), importer), (
            f"{importer} no longer imports {imported}: remove the exception"
        )


ARCHITECTURE = PACKAGE.parent / "docs" / "architecture.md"


def equation_rows() -> list[list[str]]:
    """Cells of the equation table in docs/architecture.md (rows whose first cell is a
    number)."""
    rows = []
    for line in ARCHITECTURE.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and cells[0].isdigit():
            rows.append(cells)
    return rows


def test_architecture_page_names_real_functions_for_each_equation() -> None:
    rows = equation_rows()
    assert [int(r[0]) for r in rows] == [1, 2, 3, 4, 6, 7, 9, 10, 12, 13, 14, 15]
    for eq, _, file_cell, function_cell, *_ in rows:
        path = PACKAGE / file_cell.strip("`")
        assert path.is_file(), f"eq. {eq}: {path} does not exist"
        functions = function_lengths(path.read_text(encoding="utf-8"))
        assert function_cell.strip("`") in functions, (
            f"eq. {eq}: {file_cell} has no function {function_cell}"
        )


def test_architecture_page_lists_every_layer_module() -> None:
    text = ARCHITECTURE.read_text(encoding="utf-8")
    on_disk = {p.relative_to(PACKAGE).parts[0].removesuffix(".py") for p in package_modules()}
    missing = sorted(m for m in on_disk if f"`{m}" not in text)
    assert not missing, f"docs/architecture.md does not place {missing} in a layer"


def test_the_eq_10_row_says_which_form_the_default_configuration_runs() -> None:
    from fpev_can.config import DEFAULT_CONFIG, load_config

    row = " | ".join(next(r for r in equation_rows() if r[0] == "10"))
    assert f"`{DEFAULT_CONFIG.name}`" in row
    assert f"`sre_form: {load_config().estimator.sre_form}`" in row


def test_the_service_command_imports_nothing_from_the_benchmarks() -> None:
    """``fpev-can run`` is what the vehicle PC runs: nothing of ``bench/`` in its imports."""
    path = PACKAGE / "commands" / "run.py"
    imported = imported_modules(path.read_text(encoding="utf-8"), "fpev_can.commands.run")
    assert not sorted(m for m in imported if m.startswith("fpev_can.bench"))
