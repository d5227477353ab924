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
