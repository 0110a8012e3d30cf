"""The house rules of docs/architecture.md, checked on the source: the import graph is a ladder.

Every module belongs to a room; a room imports only rooms below it (imports inside functions
count), rooms on one rung never import each other, and the few imports written inside
functions say why beside them.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[2]
# source folder -> the package it is installed as (pyproject.toml's package-dir)
PACKAGES = {"rdsgen": "rdsgen", "dicc": "dicc", "datasets": "dicc.datasets",
            "evaluation": "dicc.evaluation"}
# room -> rung; a room may import only rooms on lower rungs (and itself)
RUNGS = {
    "rdsgen": 0,
    "dicc": 1,  # the core: errors, files, devices, and the lazy facade dicc/__init__.py
    "dicc.models": 2,
    "dicc.datasets": 2,
    "dicc.hub": 3,
    "dicc.evaluation": 4,
    "dicc.train": 5,
    "dicc.bench": 5,
    "dicc.cli": 6,
}
MAX_TOP_LEVEL_MODULES = 12
MAX_FUNCTION_IMPORTS = 30
MAX_CLASS_LINES = 200


def _modules() -> dict[str, Path]:
    found = {}
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join([package, *parts])] = path
    return found


MODULES = _modules()


def room_of(module: str) -> str | None:
    """The room of a dotted module name of this project (None for third-party modules)."""
    if module == "dicc.__main__":
        return "dicc.cli"  # `python -m dicc` is the command line
    rooms = [r for r in RUNGS if module == r or module.startswith(r + ".")]
    return max(rooms, key=len) if rooms else None


def _imports(path: Path) -> list[tuple[str, int, bool]]:
    """(imported module, line, inside a function) of every import statement in `path`."""
    tree = ast.parse(path.read_text(), str(path))
    found = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                found.extend((alias.name, child.lineno, in_function) for alias in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and not child.level:
                # `from dicc import x` may name a submodule x: count the submodule
                for alias in child.names:
                    sub = f"{child.module}.{alias.name}"
                    found.append((sub if sub in MODULES else child.module, child.lineno,
                                  in_function))
            visit(child, inner)

    visit(tree, False)
    return found


def _edges() -> list[tuple[str, str, str, int, bool]]:
    """(importer room, imported room, importer file, line, inside a function)."""
    edges = []
    for module, path in MODULES.items():
        source = room_of(module)
        for target, line, in_function in _imports(path):
            room = room_of(target)
            if room is not None and room != source:
                edges.append((source, room, str(path.relative_to(ROOT)), line, in_function))
    return edges


def test_every_module_is_in_a_room():
    assert all(room_of(m) for m in MODULES), [m for m in MODULES if not room_of(m)]


def test_imports_only_go_down_the_ladder():
    wrong = [f"{file}:{line} ({source} imports {room})"
             for source, room, file, line, _ in _edges() if RUNGS[room] >= RUNGS[source]]
    assert not wrong, "imports up or across the ladder:\n" + "\n".join(wrong)


def test_rdsgen_stands_alone():
    assert not [e for e in _edges() if e[0] == "rdsgen"]


def test_the_ladder_check_catches_an_upward_import(tmp_path):
    # The check itself must be able to fail: a models file that imports the hub is caught.
    path = tmp_path / "m.py"
    path.write_text("def f():\n    from dicc.hub import checkpoint\n")
    (target, _, in_function), = _imports(path)
    assert room_of(target) == "dicc.hub" and in_function
    assert RUNGS[room_of(target)] >= RUNGS[room_of("dicc.models.m")]


def _explained(lines: list[str], line: int) -> bool:
    """Whether the import on 1-based `line` has a comment on it or above its block of imports
    (the import lines, blank lines and comments right above it)."""
    index = line - 1
    while index >= 0:
        text = lines[index].strip()
        if "#" in text:
            return True
        if index != line - 1 and text and not text.startswith(("import ", "from ")):
            return False
        index -= 1
    return False


def test_few_imports_inside_functions_each_with_its_reason():
    inside = []
    for path in MODULES.values():
        lines = path.read_text().splitlines()
        for _, line, in_function in _imports(path):
            if in_function:
                inside.append((f"{path.relative_to(ROOT)}:{line}", _explained(lines, line)))
    unexplained = sorted({where for where, explained in inside if not explained})
    assert not unexplained, "imports inside functions without a reason beside them: " + \
        ", ".join(unexplained)
    assert len({where for where, _ in inside}) <= MAX_FUNCTION_IMPORTS


def test_at_most_twelve_modules_lie_directly_in_dicc():
    top = [p.name for p in (ROOT / "dicc").glob("*.py")]
    assert len(top) <= MAX_TOP_LEVEL_MODULES, top


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_class_is_longer_than_200_lines(module):
    tree = ast.parse(MODULES[module].read_text())
    sizes = [(node.name, node.end_lineno - node.lineno + 1) for node in ast.walk(tree)
             if isinstance(node, ast.ClassDef)]
    assert not [(name, lines) for name, lines in sizes if lines > MAX_CLASS_LINES]


MODEL_FOLDERS = sorted(p.parent.name for p in (ROOT / "dicc" / "models").glob("*/__init__.py"))


def test_shared_model_code_imports_no_model_folder():
    # dicc/models/*.py is what more than one model uses; a model's own code is in its folder.
    folders = {f"dicc.models.{name}" for name in MODEL_FOLDERS}
    shared = [path for path in (ROOT / "dicc" / "models").glob("*.py")
              if path.stem not in ("__init__", "registry")]  # the registry collects them
    wrong = sorted({f"{path.relative_to(ROOT)}:{line} imports {target}"
                    for path in shared for target, line, _ in _imports(path)
                    if any(target == f or target.startswith(f + ".") for f in folders)})
    assert len(shared) > 5 and not wrong, "\n".join(wrong)


# A model folder built on another's blocks: GwcNet on PSMNet's CNN, volume and 3D blocks.
BUILT_ON = {"gwcnet": {"psmnet"}}


@pytest.mark.parametrize("folder", MODEL_FOLDERS)
def test_a_model_folder_imports_no_other_folder_and_not_the_registry(folder):
    allowed = {folder, *BUILT_ON.get(folder, ())}
    wrong = sorted({f"{path.relative_to(ROOT)}:{line} imports {target}"
                    for path in (ROOT / "dicc" / "models" / folder).rglob("*.py")
                    for target, line, _ in _imports(path)
                    if target == "dicc.models.registry"
                    or (target.startswith("dicc.models.") and target.split(".")[2] in
                        set(MODEL_FOLDERS) - allowed)})
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("folder", MODEL_FOLDERS)
def test_every_model_folder_declares_its_registry_names(folder):
    package = importlib.import_module(f"dicc.models.{folder}")
    assert package.MODELS, f"dicc/models/{folder}/__init__.py declares no MODELS"


# dicc.evaluation's subpackages by concern: each may import these beside itself. The report
# composes the others (its verdict section reads the suites' figures and verdicts).
EVALUATION_IMPORTS = {"scoring": set(), "robustness": {"scoring"}, "suites": {"scoring"},
                      "report": {"scoring", "robustness", "suites"}}


def test_evaluation_subpackages_import_only_what_they_build_on():
    found = {p.parent.name for p in (ROOT / "evaluation").glob("*/__init__.py")}
    assert found == set(EVALUATION_IMPORTS), found
    wrong = sorted({f"{path.relative_to(ROOT)}:{line} imports {target}"
                    for name, allowed in EVALUATION_IMPORTS.items()
                    for path in (ROOT / "evaluation" / name).rglob("*.py")
                    for target, line, _ in _imports(path)
                    if target.startswith("dicc.evaluation.")
                    and target.split(".")[2] not in allowed | {name}})
    # Nothing lies loose beside the subpackages but the package's own __init__.
    loose = sorted(p.name for p in (ROOT / "evaluation").glob("*.py") if p.stem != "__init__")
    assert not wrong and not loose, "\n".join(wrong + loose)


def test_every_package_folder_is_installed():
    # pyproject.toml lists the packages (package-dir maps datasets/ and evaluation/), so a new
    # folder must be named there or a wheel would leave it out.
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    dirs = {str(ROOT / d): package for package, d in setup["package-dir"].items()}
    found = set()
    for folder, package in PACKAGES.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            parts = init.parent.relative_to(ROOT / folder).parts
            found.add(".".join([dirs.get(str(ROOT / folder), package), *parts]))
    assert sorted(found - set(setup["packages"])) == []


# What names a model object in the tools: no getattr/hasattr on one outside the contract.
MODEL_NAMES = {"model", "net", "network", "loaded", "adapter", "source", "runner", "engine",
               "hosted"}
CONTRACT = "dicc.hub.contract"


def model_probes(path: Path) -> list[tuple[int, str]]:
    """(line, attribute) of each ``getattr``/``hasattr`` whose object is named like a model
    (``model``, ``loaded.model``, ``net``, ...)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in ("getattr", "hasattr") and len(node.args) >= 2):
            continue
        target, attribute = node.args[:2]
        name = target.id if isinstance(target, ast.Name) else \
            target.attr if isinstance(target, ast.Attribute) else None
        if name in MODEL_NAMES:
            what = attribute.value if isinstance(attribute, ast.Constant) else "?"
            found.append((node.lineno, str(what)))
    return found


def test_no_tool_probes_a_model_outside_the_contract():
    # Capabilities (dicc.hub.contract) are the one place a tool learns what a model can do.
    probes = sorted(f"{path.relative_to(ROOT)}:{line} probes .{what}"
                    for module, path in MODULES.items() if module != CONTRACT
                    for line, what in model_probes(path))
    assert not probes, "read loaded.capabilities instead: " + "; ".join(probes)


def test_the_probe_check_catches_a_getattr_on_a_model(tmp_path):
    tool = tmp_path / "tool.py"
    tool.write_text("def f(loaded, cfg):\n    getattr(cfg, 'x')\n"
                    "    return getattr(loaded.model, 'cpu_only', False)\n")
    assert model_probes(tool) == [(3, "cpu_only")]
