"""The demo end to end, and its replace-the-folder-cleanly behaviour."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.closedloop.envelope import DENSE_GRID
from ebs_surrogate.closedloop.model_check import hold_scenarios
from ebs_surrogate.closedloop.scenarios import known_scenarios
from ebs_surrogate.reporting.demo import DEMO_ENTRIES, _staging


def _umask() -> int:
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask


def _earlier_demo(out: Path) -> None:
    """What marks an earlier demo's folder: its report and a summary with the demo's keys."""
    out.mkdir()
    (out / "report.md").write_text("# an earlier report")
    (out / "summary.json").write_text(json.dumps(dict.fromkeys(
        ("actuator", "checks_passed", "closed_loop", "paper", "fmus", "seed"))))


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "ebs-demo"
    _earlier_demo(out)
    (out / "figures").mkdir()
    (out / "figures" / "stale.png").write_text("from an earlier run")
    code = main(["demo", "--out", str(out)])
    assert code == 0  # FMU checks passed; fidelity misses are reported, not an exit code
    return out


@pytest.mark.slow
def test_demo_writes_report_and_summary(demo_dir: Path):
    report = (demo_dir / "report.md").read_text()
    summary = json.loads((demo_dir / "summary.json").read_text())
    for section in ("## 1. Data", "## 2. Paper reproduction", "## 3. Actuator model",
                    "## 4. FMUs", "## 5. Closed loop"):
        assert section in report
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert len(images) >= 15
    for rel in images:
        assert (demo_dir / rel).is_file(), rel
    assert set(summary["paper"]["fit_percent"]) == {"2", "3", "4", "5"}
    assert set(summary["closed_loop"]["scenarios"]) >= {"step_100bar", "panic_brake"}
    for key in ("paper_n4", "actuator", "physics"):
        assert summary["fmus"][key]["validate_fmu"] == []
    for key in ("paper_n4", "actuator"):
        assert summary["fmus"][key]["identical"]
    # Numbers in the report come from the summary.
    fit = summary["actuator"]["fit"]["val2"]["actuator_pressure"]["fit_percent"]
    assert f"{fit:.2f}" in report
    # The verdict leads, and nothing bad about the paper models is left out.
    assert f"**Overall: {'PASSED' if summary['checks_passed'] else 'FAILED'}**" in report
    arx = summary["paper"]["arx_fit_percent"]["val2"]["actuator_pressure"]
    assert "| ARX (linear, same regressors) | 1 |" in report and f"{arx:.2f}" in report
    for verdicts in summary["paper"]["verdicts"].values():
        assert all(v in report for v in verdicts)
    for n, message in summary["paper"]["not_converged"].items():
        assert f"n = {n}: {message}" in report
    # ... once, in the study's words, not again in the library's among the run's notes
    assert not any("max_iter" in note for note in summary["notes"])
    # The actuator model file carries the closed-loop check, as one from `train` does.
    model = json.loads((demo_dir / "models" / "actuator.json").read_text())
    check = model["metrics"]["closed_loop_check"]
    # the scenarios, the dense grid and the two held steps (for any data top above 10 bar)
    assert check["runs"] == len(known_scenarios()) + len(DENSE_GRID.scenarios()) + len(
        hold_scenarios(200.0))
    assert summary["actuator"]["closed_loop_lowest_pressure"] == check["lowest_pressure"]
    # The preset's checked term: kept (and in the model) or dropped (and said so in the report).
    dropped = summary["actuator"]["dropped_terms"]["terms"]
    terms = [t["signal"] for t in model["structure"]["terms"]]
    assert ("actuator_pressure" in terms) == (dropped == [])
    assert ("**Trained without `actuator_pressure(k-1)`:**" in report) == bool(dropped)
    # The closed loop runs the full envelope grid: 29 step cells and 8 ramps.
    assert summary["closed_loop"]["grid_name"] == "full"
    assert len(summary["closed_loop"]["grid"]) == 37
    # Every validation term beyond the training data by more than 1 % of its range is named.
    far = [(name, e["term"]) for name, found in summary["actuator"]["excursions"].items()
           for e in found if e["beyond"] >= 0.01]
    if far:
        line = next(x for x in report.splitlines()
                    if x.startswith("**Validation data beyond the training data**"))
        for name, term in far:
            assert f"{name}: `{term}`" in line


@pytest.mark.slow
def test_train_on_the_demos_data_reproduces_its_model_file(demo_dir: Path, tmp_path: Path):
    """The demo trained on the data in memory, before they were written with 9 digits: the
    model `train` gave from the demo's own `data/` differed from `models/actuator.json`."""
    data = demo_dir / "data"
    out = tmp_path / "actuator.json"
    assert main(["train", "--preset", "actuator", "--data", str(data / "train.csv"),
                 "--data", str(data / "steps.csv"), "--out", str(out)]) == 0
    assert out.read_bytes() == (demo_dir / "models" / "actuator.json").read_bytes()


@pytest.mark.slow
def test_demo_replaced_the_old_folder(demo_dir: Path):
    assert not (demo_dir / "figures" / "stale.png").exists()
    assert {p.name for p in demo_dir.iterdir()} <= DEMO_ENTRIES
    assert (demo_dir.stat().st_mode & 0o777) == 0o777 & ~_umask()
    leftovers = [p.name for p in demo_dir.parent.iterdir() if p.name.startswith(".ebs-demo")]
    assert leftovers == []


def test_failed_run_keeps_the_previous_folder(tmp_path: Path):
    out = tmp_path / "d"
    _earlier_demo(out)
    with pytest.raises(RuntimeError), _staging(out) as stage:
        (stage / "half.txt").write_text("half")
        raise RuntimeError("boom")
    assert sorted(p.name for p in out.iterdir()) == ["report.md", "summary.json"]
    assert (out / "report.md").read_text() == "# an earlier report"
    assert [p.name for p in tmp_path.iterdir()] == ["d"]


def test_demo_out_is_a_file(tmp_path: Path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    assert main(["demo", "--out", str(target / "sub")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--out" in err
    # it named the file in the way, not mkdir's "cannot write there (File exists)"
    assert f"{target} is not a directory" in err
    assert main(["demo", "--out", str(target)]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err


@pytest.mark.parametrize("where", ["", ".", "..", "mine"])
def test_demo_refuses_a_folder_it_would_destroy(tmp_path: Path, capsys, monkeypatch, where):
    """The demo replaces its whole folder: not the current folder or one above it, and not a
    folder of someone else's files; refused before any work, nothing touched."""
    home = tmp_path / "home"
    (home / "mine").mkdir(parents=True)
    (home / "mine" / "thesis.tex").write_text("months of work")
    monkeypatch.chdir(home)
    assert main(["demo", "--out", where]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err
    assert (home / "mine" / "thesis.tex").read_text() == "months of work"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["home", "mine", "thesis.tex"]


@pytest.mark.parametrize("extra", ["summary only", "a file more", "another summary"])
def test_demo_refuses_a_folder_of_another_command(tmp_path: Path, capsys, extra: str):
    # `test --out DIR` and `fidelity --out DIR` write a summary.json too: the demo took such a
    # folder for its own and replaced it, with the user's notes in it.
    out = tmp_path / "suite"
    out.mkdir()
    (out / "summary.json").write_text('{"passed": 1, "failed": 0}')
    if extra == "a file more":
        _earlier_demo(tmp_path / "d")
        out = tmp_path / "d"
        (out / "notes.txt").write_text("mine")
    elif extra == "another summary":
        (out / "report.md").write_text("# a report")
    before = sorted((p.name, p.read_bytes()) for p in out.iterdir())
    assert main(["demo", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not an earlier demo's" in err
    assert sorted((p.name, p.read_bytes()) for p in out.iterdir()) == before


def test_the_paper_study_states_a_fit_that_used_its_budget_instead_of_warning(short_dir: Path):
    import warnings

    from ebs_surrogate.data import read_csv
    from ebs_surrogate.reporting.paper_study import run_paper_study

    train = read_csv(short_dir / "train.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        study = run_paper_study(train, {}, n_values=(2,), max_iter=2)
    assert study.fit_messages[2].startswith("reached max_iter=2")


def test_the_fmu_check_allows_the_native_runtimes_rounding() -> None:
    """`demo --seed 2` reported 'FMU checks failed' although every FMU validated: the native
    FMU's free run over val2 came within 1.14e-12 of the Python one's peak (2.1e-10 bar), past
    the 1e-12 that the pythonfmu FMUs, which run the package's own code, meet.  The C runtime
    does the same arithmetic in another order, and its rounding grows over a free run; a wrong
    model constant differs by 1e-6 or more."""
    from ebs_surrogate.reporting.demo import fmu_matches

    seed2_val2 = {"val1": {"max_rel_diff": 6.0e-13}, "val2": {"max_rel_diff": 1.14e-12}}
    assert fmu_matches("actuator_native", seed2_val2)
    assert not fmu_matches("actuator", seed2_val2)  # the pythonfmu FMU: its own code, 1e-12
    assert fmu_matches("actuator", {"val1": {"max_rel_diff": 0.0}})
    assert not fmu_matches("actuator_native", {"val2": {"max_rel_diff": 1e-7}})
