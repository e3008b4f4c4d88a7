"""The layout's rules, checked on the source (ARCHITECTURE.md states them).

Each rule reads the Python files with :mod:`ast`; a violation names the file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {
    "schemas": "schemas",
    "agent": "agent",
    "coordinator": "coordinator",
    "simswarm": "simswarm",
}
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80

# Within odocal.coordinator, what each part may import (besides itself, odocal.schemas and
# odocal.agent's bus client). The top-level modules are the application layer unless listed.
COORDINATOR_LAYERS = {
    "estimation": set(),
    "results": {"estimation", "store"},
    "recording": {"results", "estimation"},
    "campaign": {"results", "estimation", "store", "fleet_bus"},
    "store": set(),
    "fleet_bus": set(),
}


#: The top package's own files (its subpackages are the links to the folders above).
TOP = ROOT / "src" / "odocal"


def _sources() -> list[Path]:
    files: list[Path] = sorted(TOP.glob("*.py"))
    for folder in PACKAGES.values():
        files += sorted((ROOT / folder).rglob("*.py"))
    return files


def _module_name(path: Path) -> str:
    rel = path.relative_to(TOP if path.parent == TOP else ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(["odocal", *parts])


def test_the_top_package_links_every_folder_and_imports_no_subpackage() -> None:
    for folder in PACKAGES.values():
        link = TOP / folder
        assert link.is_symlink() and link.resolve() == (ROOT / folder).resolve(), link
    bad = [
        f"{p.relative_to(ROOT)}:{line} {name}"
        for p, tree in PARSED
        if p.parent == TOP
        for line, name in _imports(tree, _module_name(p))
        if name != "odocal.__version__"
    ]
    assert not bad, bad


def _imports(tree: ast.AST, module: str) -> list[tuple[int, str]]:
    """Every ``odocal.…`` module imported, with its line (relative imports resolved)."""
    found: list[tuple[int, str]] = []
    package = module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base]) if base else ".".join(anchor)
            found += [(node.lineno, f"{base}.{a.name}") for a in node.names]
            found.append((node.lineno, base))
    return [(line, name) for line, name in found if name.startswith("odocal.")]


def _is_compiled(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    for deco in fn.decorator_list:
        target = deco.func if isinstance(deco, ast.Call) else deco
        if "njit" in ast.unparse(target) or "numba" in ast.unparse(target):
            return True
    return False


PARSED = [(p, ast.parse(p.read_text(), filename=str(p))) for p in _sources()]


def test_modules_are_at_most_500_lines() -> None:
    long = [
        f"{p.relative_to(ROOT)}: {n} lines"
        for p, _ in PARSED
        if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES
    ]
    assert not long, long


def test_no_function_over_80_lines_except_compiled_kernels() -> None:
    long = []
    for path, tree in PARSED:
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and not _is_compiled(node):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} {n} lines")
    assert not long, long


def test_no_module_level_getattr_shims() -> None:
    shims = [
        f"{p.relative_to(ROOT)}:{node.lineno}"
        for p, tree in PARSED
        for node in tree.body
        if isinstance(node, ast.FunctionDef) and node.name == "__getattr__"
    ]
    assert not shims, shims


def test_schemas_import_nothing_else_of_odocal() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line} {name}"
        for p, tree in PARSED
        if p.relative_to(ROOT).parts[0] == "schemas"
        for line, name in _imports(tree, _module_name(p))
        if not name.startswith(("odocal.schemas", "odocal.__version__"))
    ]
    assert not bad, bad


def test_agent_does_not_import_the_simulator_or_the_coordinator() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line} {name}"
        for p, tree in PARSED
        if p.relative_to(ROOT).parts[0] == "agent"
        for line, name in _imports(tree, _module_name(p))
        if name.startswith(("odocal.simswarm", "odocal.coordinator"))
    ]
    assert not bad, bad
    text = "\n".join(p.read_text() for p, _ in PARSED if p.relative_to(ROOT).parts[0] == "agent")
    assert "sys.modules" not in text, "the agent looks the simulator up in sys.modules"


def test_simulator_does_not_import_the_coordinator() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line} {name}"
        for p, tree in PARSED
        if p.relative_to(ROOT).parts[0] == "simswarm"
        for line, name in _imports(tree, _module_name(p))
        if name.startswith("odocal.coordinator")
    ]
    assert not bad, bad


def _coordinator_part(module: str) -> str:
    parts = module.split(".")
    return parts[2] if len(parts) > 2 else ""


@pytest.mark.parametrize("part", sorted(COORDINATOR_LAYERS))
def test_coordinator_imports_point_one_way(part: str) -> None:
    allowed = COORDINATOR_LAYERS[part] | {part}
    bad = []
    for path, tree in PARSED:
        module = _module_name(path)
        if not module.startswith("odocal.coordinator.") or _coordinator_part(module) != part:
            continue
        for line, name in _imports(tree, module):
            if name.startswith("odocal.coordinator.") and _coordinator_part(name) not in allowed:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
            if part == "estimation" and name.startswith("odocal.agent"):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, bad


def test_coordinator_is_subpackages_plus_the_app_layer() -> None:
    folder = ROOT / "coordinator"
    subpackages = {p.name for p in folder.iterdir() if (p / "__init__.py").exists()}
    assert subpackages >= {"estimation", "results", "campaign", "recording"}
    flat = {p.stem for p in folder.glob("*.py")} - {"__init__"}
    assert flat <= {"cli", "app", "sim_process", "store", "fleet_bus"}, flat


def _private_imports(tree: ast.AST) -> list[tuple[int, str]]:
    return [
        (node.lineno, f"{node.module}.{a.name}")
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("odocal")
        for a in node.names
        if a.name.startswith("_") and not a.name.startswith("__")
    ]


def test_no_module_imports_another_modules_underscore_names() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line} {name}"
        for p, tree in PARSED
        for line, name in _private_imports(tree)
    ]
    assert not bad, bad


def test_one_definition_of_every_bus_message() -> None:
    from odocal.schemas import bus

    names = {
        n for n, v in vars(bus).items() if isinstance(v, type) and issubclass(v, bus.BusMessage)
    }
    dup = []
    for path, tree in PARSED:
        if path.relative_to(ROOT).parts[0] == "schemas":
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and node.name in names:
                dup.append(f"{path.relative_to(ROOT)}:{node.lineno} class {node.name}")
    assert not dup, dup


# Attributes every Python object or namedtuple offers under an underscore name.
PUBLIC_UNDERSCORE = {"_replace", "_asdict", "_fields", "_make", "_exit", "_getframe"}


def test_no_object_reaches_into_another_objects_underscore_names() -> None:
    """``x._name`` only on ``self`` and ``cls``: parts talk through public APIs."""
    bad = []
    for path, tree in PARSED:
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and node.attr.startswith("_")):
                continue
            if node.attr.startswith("__") or node.attr in PUBLIC_UNDERSCORE:
                continue
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                continue
            if isinstance(owner, ast.Call) and ast.unparse(owner.func) == "super":
                continue
            bad.append(f"{path.relative_to(ROOT)}:{node.lineno} {ast.unparse(node)}")
    assert not bad, bad


def test_a_module_alias_means_one_module_everywhere() -> None:
    """``import odocal.x.y as A``: every ``A`` in the project names the same module."""
    meaning: dict[str, set[str]] = {}
    files = [
        *PARSED,
        *[(p, ast.parse(p.read_text())) for p in sorted((ROOT / "tests").rglob("*.py"))],
    ]
    for _path, tree in files:
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("odocal"):
                for a in node.names:
                    if a.asname and a.asname != a.name and a.name[0].islower():
                        meaning.setdefault(a.asname, set()).add(f"{node.module}.{a.name}")
    clashes = {alias: sorted(mods) for alias, mods in meaning.items() if len(mods) > 1}
    assert not clashes, clashes


def test_no_re_export_shims() -> None:
    """A name is imported from the module that defines it (``__all__`` facades excepted)."""
    shims = [
        f"{p.relative_to(ROOT)}:{i}"
        for p, _ in PARSED
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if "noqa: F401" in line
    ]
    assert not shims, shims
