"""rdsgen stands alone (numpy, h5py): no module of it imports dicc, which depends on rdsgen."""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import rdsgen

PACKAGE = Path(rdsgen.__file__).parent


def _imported(source: str) -> Iterator[str]:
    """Absolute names that `source` imports anywhere: at the top, inside functions, and
    through importlib.import_module or __import__ with a literal name."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            yield node.module
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant)
              and getattr(node.func, "attr", getattr(node.func, "id", None))
              in ("import_module", "__import__")):
            yield node.args[0].value


def _is_dicc(name: str) -> bool:
    return name == "dicc" or name.startswith("dicc.")


def test_the_import_finder_sees_imports_inside_functions():
    source = ("def f():\n    from dicc.errors import UsageError\n"
              "def g():\n    import importlib\n    importlib.import_module('dicc.cli')\n")
    assert [name for name in _imported(source) if _is_dicc(name)] == ["dicc.errors", "dicc.cli"]


def test_no_rdsgen_module_imports_dicc():
    files = sorted(PACKAGE.rglob("*.py"))
    assert {"cli.py", "io.py", "config.py", "generate.py"} <= {f.name for f in files}
    found = [f"{f.relative_to(PACKAGE.parent)}: {name}" for f in files
             for name in _imported(f.read_text()) if _is_dicc(name)]
    assert found == []


def test_rdsgen_runs_where_dicc_cannot_be_imported(tmp_path):
    """A real process in which `import dicc` fails: the command still generates and merges."""
    out = tmp_path / "rds.h5"
    code = (
        "import sys\n"
        "sys.modules['dicc'] = None  # any import of dicc now raises ImportError\n"
        "from rdsgen.cli import main\n"
        "tiny = ['--height', '32', '--width', '64', '--max-disp', '16', '--min-disp', '2']\n"
        f"assert main([*tiny, '--n', '2', '--out', {str(out)!r}]) == 0\n"
        f"assert main([*tiny, '--n', '2', '--out', {str(out)!r}]) == 2  # exists: UsageError\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert out.is_file()


def test_reading_rdsgen_files_does_not_load_the_renderer():
    """Every dicc command imports rdsgen.errors, and the loaders rdsgen.io: neither may pay
    for numba's start-up, which only rendering needs."""
    code = ("import sys\nimport dicc.errors, rdsgen.io, rdsgen.export\n"
            "heavy = ('numba', 'rdsgen.render', 'rdsgen.frame')\n"
            "loaded = sorted(m for m in heavy if m in sys.modules)\n"
            "assert not loaded, loaded\n"
            "from rdsgen import generate_frame\nassert 'numba' in sys.modules\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
