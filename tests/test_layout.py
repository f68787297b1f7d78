"""The import rules of DESIGN section 1, read from the source (every import, lazy ones too).

`shared/` never imports `services/`; `shared/env` and `shared/rl` never import Zenoh; the
services and their plumbing never import the commands above them (`services/__init__.py`).
"""

import ast
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SERVICE_LAYER = (
    *("actor", "learner", "curriculum", "evaluator"),
    *("common", "flags", "statusline", "supervise"),
)
"""The packages and modules under services/ below the command line."""


def python_files(*paths: str) -> list[Path]:
    """Return the .py files of each path (a folder, or a module without its suffix)."""
    files = []
    for path in map(ROOT.joinpath, paths):
        assert path.is_dir() or path.with_suffix(".py").is_file(), f"no module {path}"
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path.with_suffix(".py")]
    return files


def imported_modules(path: Path, root: Path = ROOT) -> set[str]:
    """Return every module a file imports: import statements, lazy or not, and import_module."""
    package = path.relative_to(root).parent.parts
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else ()
            found.add(".".join([*base, *([node.module] if node.module else [])]))
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module":
            name = node.args[0]
            if isinstance(name, ast.JoinedStr):  # f"services.{module}": its constant start
                name = name.values[0]
            if isinstance(name, ast.Constant):
                found.add(str(name.value))
    return found


def offenders(files: list[Path], forbidden: Callable[[list[str]], bool]) -> list[str]:
    """Return 'file: module' for each import whose dotted parts ``forbidden`` flags."""
    return [
        f"{path.relative_to(ROOT)}: {module}"
        for path in files
        for module in sorted(imported_modules(path))
        if forbidden(module.split("."))
    ]


def test_the_library_never_imports_the_services():
    assert offenders(python_files("shared"), lambda parts: parts[0] == "services") == []


def test_env_and_rl_never_import_zenoh():
    files = python_files("shared/env", "shared/rl")
    assert offenders(files, lambda parts: parts[0] == "zenoh") == []


def test_the_services_never_import_the_commands():
    files = python_files(*(f"services/{name}" for name in SERVICE_LAYER))

    def command(parts: list[str]) -> bool:
        return parts[0] == "services" and len(parts) > 1 and parts[1] not in SERVICE_LAYER

    assert offenders(files, command) == []


def test_the_checker_sees_lazy_relative_and_dynamic_imports(tmp_path):
    source = tmp_path / "services" / "learner" / "m.py"
    source.parent.mkdir(parents=True)
    source.write_text(
        "import importlib\n"
        "from . import guard\n"
        "def f(name):\n"
        "    from ..up import main\n"
        "    importlib.import_module(f'services.{name}')\n"
        "    return importlib.import_module('services.play')\n"
    )
    assert imported_modules(source, tmp_path) == {
        *("importlib", "services.learner", "services.up", "services.", "services.play")
    }


def test_the_flags_need_no_torch():
    # every service builds its flags with services.flags; the curriculum service imports no torch
    # and starts in about a second, and so should its command line
    code = "import sys, services.curriculum.service; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
