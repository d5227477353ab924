"""The package's imports go one way, as the README's "Layout" says.

basics <- data <- plant <- identification <- fmu <- closedloop <- reporting <- cli, and
``runtime/`` (the code that ships in every pythonfmu surrogate FMU) imports nothing of the
package.  The one exception is documented: the closed-loop jobs import ``reporting``'s plot
modules inside the functions that draw them.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ebs_surrogate"

#: Sub-packages from the bottom layer up; top-level modules are the basics.
LAYERS = ("data", "plant", "identification", "fmu", "closedloop", "reporting", "cli")

#: (importing layer, imported module) allowed upwards, inside a function only.
DEFERRED_UPWARD = {
    ("closedloop", "ebs_surrogate.reporting.plots"),
    ("closedloop", "ebs_surrogate.reporting.envelope_plots"),
}


def _module_name(path: Path) -> tuple[str, str]:
    """(dotted module name, dotted package the module's relative imports start from)."""
    parts = ("ebs_surrogate", *path.relative_to(PACKAGE).with_suffix("").parts)
    if parts[-1] == "__init__":
        name = ".".join(parts[:-1])
        return name, name
    return ".".join(parts), ".".join(parts[:-1])


def _layer(module: str) -> str:
    """``runtime``, one of :data:`LAYERS`, ``basics`` (top-level modules) or ``package``."""
    parts = module.split(".")
    if len(parts) == 1:
        return "package"
    if parts[1] == "runtime" or parts[1] in LAYERS:
        return parts[1]
    return "basics"


def _rank(layer: str) -> int:
    return -1 if layer == "basics" else LAYERS.index(layer)


def _is_module(dotted: str) -> bool:
    path = PACKAGE.parent.joinpath(*dotted.split("."))
    return path.is_dir() or path.with_suffix(".py").is_file()


def _imports(path: Path) -> list[tuple[str, int, bool]]:
    """Every package module ``path`` imports: (module, line, inside a function)."""
    _, package = _module_name(path)
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    in_function: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            in_function.update(id(n) for n in ast.walk(node) if n is not node)
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Import | ast.ImportFrom):
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            # `from .. import errors` imports the module ebs_surrogate.errors
            targets = [f"{module}.{a.name}" if _is_module(f"{module}.{a.name}") else module
                       for a in node.names]
        for t in targets:
            if t == "ebs_surrogate" or t.startswith("ebs_surrogate."):
                found.append((t, node.lineno, id(node) in in_function))
    return found


def _violations() -> list[str]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        name, _ = _module_name(path)
        src = _layer(name)
        if src == "package":
            continue
        for target, line, deferred in _imports(path):
            dst = _layer(target)
            where = f"{path.relative_to(PACKAGE.parent)}:{line} imports {target}"
            if src == "runtime":
                if dst != "runtime":
                    out.append(f"{where}: runtime/ imports nothing of the package")
            elif dst not in ("runtime", "package") and _rank(dst) > _rank(src) and not (
                    deferred and (src, target) in DEFERRED_UPWARD):
                out.append(f"{where}: {src} may not import {dst} (a higher layer)")
    return out


def test_imports_go_one_way():
    assert _violations() == []


def test_the_check_sees_an_upward_import(tmp_path, monkeypatch):
    # the check itself must be able to fail: a data module importing the closed loop
    pkg = tmp_path / "ebs_surrogate"
    (pkg / "data").mkdir(parents=True)
    (pkg / "runtime").mkdir()
    (pkg / "closedloop").mkdir()
    (pkg / "reporting").mkdir()
    for f in ("__init__.py", "errors.py", "reporting/plots.py"):
        (pkg / f).write_text("")
    (pkg / "data" / "bad.py").write_text("from ..closedloop import harness\n")
    (pkg / "runtime" / "bad.py").write_text("def f():\n    from .. import errors\n")
    (pkg / "closedloop" / "ok.py").write_text(
        "def draw():\n    from ..reporting import plots\n")
    (pkg / "closedloop" / "bad.py").write_text("from ..reporting import plots\n")
    monkeypatch.setattr(f"{__name__}.PACKAGE", pkg)
    found = _violations()
    assert len(found) == 3, found
    assert any("data/bad.py:1" in v and "data may not import closedloop" in v for v in found)
    assert any("runtime/bad.py:2" in v for v in found)
    assert any("closedloop/bad.py:1" in v and "reporting" in v for v in found)


@pytest.mark.parametrize("module, layer", [
    ("ebs_surrogate.errors", "basics"),
    ("ebs_surrogate.runtime.canfis", "runtime"),
    ("ebs_surrogate.fmu.slaves.slave_base", "fmu"),
    ("ebs_surrogate", "package"),  # `from .. import __version__` (its names load lazily)
])
def test_layer_of_a_module(module, layer):
    assert _layer(module) == layer
