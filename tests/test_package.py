"""Package facts: version, lazy scikit-learn import, no citations of files outside the repo."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import ebs_surrogate
from ebs_surrogate.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_version_comes_from_package_metadata(capsys):
    assert ebs_surrogate.__version__ == version("ebs-surrogate")
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert capsys.readouterr().out.split() == ["ebs-surrogate", version("ebs-surrogate")]


def test_importing_the_package_does_not_import_scikit_learn():
    code = "import sys, ebs_surrogate.cli; print('sklearn' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_no_citation_of_documents_outside_the_repository():
    banned = ["PLANT" + ".md", "DESIGN" + ".md", "STYLE" + ".md", "../" + "shared"]
    files = [ROOT / "README.md", *ROOT.glob("docs/*.md")]
    for sub in ("ebs_surrogate", "tests", "sims", "benchmarks"):
        files += [p for p in (ROOT / sub).rglob("*") if p.suffix in (".py", ".toml", ".md")]
    hits = [f"{p.relative_to(ROOT)}: {b}" for p in files for b in banned
            if b in p.read_text(encoding="utf-8")]
    assert hits == []


def test_public_api_names_import_and_are_documented():
    """Every name of ``ebs_surrogate.__all__`` resolves; classes and functions have a docstring of
    their own, constants a ``#:`` comment where they are defined."""
    import inspect
    import re

    undocumented = []
    for name in ebs_surrogate.__all__:
        value = getattr(ebs_surrogate, name)
        if inspect.isclass(value) or inspect.isroutine(value):
            doc = inspect.getdoc(value) or ""
            if not doc.strip() or (inspect.isclass(value) and value.__doc__ is None):
                undocumented.append(name)
        elif name != "__version__":
            module = next(m for m in (getattr(ebs_surrogate, "_LAZY", {}).get(name),
                                      "ebs_surrogate.signals", "ebs_surrogate.units")
                          if m and hasattr(__import__(m, fromlist=[name]), name))
            source = inspect.getsource(__import__(module, fromlist=[name]))
            if not re.search(rf"^#:.*\n(?:#:.*\n)*{name}\b", source, re.M):
                undocumented.append(name)
    assert undocumented == []


def test_public_api_exports_no_internals():
    internals = {"Premises", "Evaluator", "forward", "params_from_dict", "params_to_dict"}
    assert internals.isdisjoint(ebs_surrogate.__all__)
    assert {"train_model", "TrainingSettings", "PRESETS", "evaluate_model", "load_model",
            "save_model", "export_model_fmu", "run_closed_loop_job", "load_scenario",
            "run_fidelity_job", "make_controller", "read_csv", "write_csv", "read_mdf",
            "write_mdf"} <= set(ebs_surrogate.__all__)


def test_importing_the_package_imports_no_heavy_dependency():
    code = ("import sys, ebs_surrogate; "
            "print(sorted(m for m in ('sklearn', 'fmpy', 'control', 'matplotlib') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_shipped_runtime_imports_only_numpy_and_the_standard_library(tmp_path: Path) -> None:
    # The files an FMU carries (fmu.export.RUNTIME_MODULES), copied into a private package and
    # imported by a fresh isolated interpreter whose path holds that folder and numpy only.
    import subprocess
    import sys

    import numpy

    from ebs_surrogate.fmu.export import RUNTIME_MODULES

    pkg = tmp_path / "private_runtime"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    root = Path(__file__).resolve().parents[1] / "ebs_surrogate"
    for rel in RUNTIME_MODULES:
        (pkg / Path(rel).name).write_bytes((root / rel).read_bytes())
    numpy_site = str(Path(numpy.__file__).resolve().parents[1])
    script = (
        "import sys\n"
        f"sys.path[:] = [p for p in sys.path if 'site-packages' not in p] + [{str(tmp_path)!r}, "
        f"{numpy_site!r}]\n"
        "import private_runtime.narx as narx, private_runtime.canfis as canfis\n"
        "bad = sorted(m.split('.')[0] for m in sys.modules if m.split('.')[0] not in "
        "sys.stdlib_module_names and m.split('.')[0] not in ('numpy', 'private_runtime', "
        "'__main__'))\n"
        "print(','.join(sorted(set(bad))))\n"
    )
    # -I: no environment, no user site; -S: no site-packages (nor their .pth start-up hooks).
    out = subprocess.run([sys.executable, "-I", "-S", "-c", script], capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "", out.stdout


def test_the_workflow_example_uses_only_files_it_makes_or_generate_writes():
    """Every file the package docstring's example reads is under ``data/`` (what ``generate``
    writes) or written by an earlier line of the example (it once ran a closed loop on a
    ``plant.fmu`` it never made).  The example ran as written when this test was added."""
    import ast
    import re
    import textwrap

    doc = ebs_surrogate.__doc__ or ""
    code = textwrap.dedent(doc.split("::", 1)[1].split("\nNames load on first use")[0])
    made: set[str] = set()
    for stmt in ast.parse(code).body:
        for call in (n for n in ast.walk(stmt) if isinstance(n, ast.Call)):
            func = ast.unparse(call.func)
            files = [a.value for a in call.args if isinstance(a, ast.Constant)
                     and isinstance(a.value, str) and re.search(r"\.(csv|json|fmu)$", a.value)]
            writes = files[-1:] if func in ("ebs.save_model", "ebs.export_model_fmu") else []
            for name in files:
                if name in writes:
                    made.add(name)
                else:
                    assert name.startswith("data/") or name in made, f"{func} reads {name}"
    assert {"actuator.fmu", "paper.fmu"} <= made
