"""No module uses another package's private name (issue 29 item 4): a name that starts with one underscore is
private to its subpackage of rlc_cli (rlc_cli.runner, rlc_cli.analysis, rlc_cli.cli, ...; the top-level modules
such as compose.py are each their own package). Checked over the whole package by reading its source (ast), both
as `from X import _y` and as `mod._y` on an imported rlc_cli module."""
import ast
from pathlib import Path

import rlc_cli

ROOT = Path(rlc_cli.__file__).parent


def _package(module: str) -> str:
    """rlc_cli.runner.rundir -> rlc_cli.runner; rlc_cli.compose -> rlc_cli.compose (a top-level module is its own)."""
    parts = module.split(".")
    if len(parts) >= 2 and (ROOT / parts[1]).is_dir():
        return ".".join(parts[:2])
    return module


def _module_of(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(module: str, node: ast.ImportFrom, is_init: bool) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    base = base if is_init else base[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def violations(path: Path, source: str) -> list[str]:
    module, is_init = _module_of(path), path.name == "__init__.py"
    own, found, mods = _package(module), [], {}
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _resolve(module, node, is_init)
            if not target.startswith("rlc_cli"):
                continue
            for a in node.names:
                if _private(a.name) and _package(target) != own:
                    found.append(f"{module}:{node.lineno} imports {target}.{a.name}")
                if (ROOT.parent / (target.replace(".", "/") + f"/{a.name}.py")).is_file() or \
                        (ROOT.parent / (target.replace(".", "/") + f"/{a.name}")).is_dir():
                    mods[a.asname or a.name] = f"{target}.{a.name}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("rlc_cli") and a.asname:
                    mods[a.asname] = a.name
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in mods \
                and _private(node.attr) and _package(mods[node.value.id]) != own:
            found.append(f"{module}:{node.lineno} reads {mods[node.value.id]}.{node.attr}")
    return found


def test_no_module_uses_another_packages_private_name():
    found = [v for f in sorted(ROOT.rglob("*.py")) for v in violations(f, f.read_text())]
    assert found == []


def test_the_check_sees_both_forms():
    """The check itself: a private import from another package and a private attribute of an imported module are
    found; the same inside one package is not."""
    runner = ROOT / "runner" / "x.py"
    assert violations(runner, "from ..analysis.runs import _alive\n") == [
        "rlc_cli.runner.x:1 imports rlc_cli.analysis.runs._alive"]
    assert violations(runner, "from ..analysis import runs\nruns._alive(1)\n") == [
        "rlc_cli.runner.x:2 reads rlc_cli.analysis.runs._alive"]
    assert violations(runner, "from .rundir import _finite\nfrom . import rundir\nrundir._finite(1)\n") == []
    assert violations(ROOT / "cli" / "run.py", "from ..runner import _write_json\n") == [
        "rlc_cli.cli.run:1 imports rlc_cli.runner._write_json"]
    assert violations(ROOT / "cli" / "resume.py", "from .run import _interrupt_code\n") == []  # one package
    assert violations(ROOT / "compose.py", "from .config import _private\n") == [
        "rlc_cli.compose:1 imports rlc_cli.config._private"]
