"""``ebs-surrogate test --update-baseline``: the baselines of a whole suite in one run.

A suite's baselines took one ``closed-loop --update-baseline`` run per scenario.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ebs_surrogate.cli import main

SCENARIOS = ["--scenario", "step_small", "--scenario", "hold_50bar"]


def _test(out: Path, *args: str) -> list[str]:
    return ["test", "--plant", "physics", *SCENARIOS, "--out", str(out), *args]


def test_update_writes_every_baseline_and_the_next_run_compares_with_them(tmp_path, capsys):
    base = tmp_path / "mybase"
    base.mkdir()
    assert main(_test(tmp_path / "r1", "--baseline", str(base), "--update-baseline")) == 0
    out = capsys.readouterr().out
    for name in ("step_small", "hold_50bar"):
        assert f"baseline {base / name}.json written" in out
        doc = json.loads((base / f"{name}.json").read_text(encoding="utf-8"))
        metrics = json.loads((tmp_path / "r1" / name / "metrics.json").read_text())["metrics"]
        assert doc["scenario"] == name and doc["metrics"] == metrics
    rows = json.loads((tmp_path / "r1" / "summary.json").read_text())["scenarios"]
    assert [r["baseline_updated"] for r in rows] == [True, True]
    # the regression check against them: nominal matches, detuned is caught on both
    assert main(_test(tmp_path / "r2", "--baseline", str(base))) == 0
    assert capsys.readouterr().out.count("baseline matches") == 2
    assert main(_test(tmp_path / "r3", "--baseline", str(base), "--controller", "detuned")) == 1
    assert capsys.readouterr().out.count("metric(s) off") == 2


def test_update_keeps_the_tolerances_of_the_file_it_replaces(tmp_path):
    base = tmp_path / "mybase"
    base.mkdir()
    assert main(_test(tmp_path / "r1", "--baseline", str(base), "--update-baseline")) == 0
    f = base / "step_small.json"
    doc = json.loads(f.read_text(encoding="utf-8"))
    doc["tolerances"] = {"t90": {"rel": 0.5}}
    doc["metrics"]["t90"] = 99.0
    f.write_text(json.dumps(doc), encoding="utf-8")
    assert main(_test(tmp_path / "r2", "--baseline", str(base), "--update-baseline")) == 0
    again = json.loads(f.read_text(encoding="utf-8"))
    assert again["tolerances"] == {"t90": {"rel": 0.5}} and again["metrics"]["t90"] < 1.0


def test_a_run_that_does_not_complete_leaves_its_baseline(tmp_path, capsys, monkeypatch):
    """A factory whose update raises after 50 samples: the run fails and its file stays."""
    (tmp_path / "breaks_late.py").write_text(
        "from ebs_surrogate.closedloop.controllers import make_controller\n"
        "class Late:\n"
        "    def __init__(self):\n"
        "        self.c = make_controller('nominal', sample_time=0.001)\n"
        "        self.sample_time = 0.001\n"
        "        self.k = 0\n"
        "    def reset(self):\n"
        "        self.c.reset(); self.k = 0\n"
        "    def update(self, r, m):\n"
        "        self.k += 1\n"
        "        if self.k > 50:\n"
        "            raise RuntimeError('late')\n"
        "        return self.c.update(r, m)\n"
        "def make():\n"
        "    return Late()\n", encoding="utf-8")
    base = tmp_path / "mybase"
    base.mkdir()
    old = base / "step_small.json"
    assert main(_test(tmp_path / "r0", "--baseline", str(base), "--update-baseline")) == 0
    before = old.read_bytes()
    capsys.readouterr()
    monkeypatch.syspath_prepend(str(tmp_path))
    code = main(_test(tmp_path / "r1", "--baseline", str(base), "--update-baseline",
                      "--controller", "breaks_late:make"))
    out = capsys.readouterr().out
    assert code == 1
    assert f"baseline {old} not updated: the run did not complete" in out
    assert old.read_bytes() == before


@pytest.mark.parametrize("args, message", [
    (["--update-baseline"], "--update-baseline needs a baseline directory or file"),
    (["--baseline", "--update-baseline"], "--update-baseline: the shipped baselines are "
                                          "read-only"),
    (["--baseline", "one.json", "--update-baseline"], "a suite of 2 scenarios needs a "
                                                      "baseline directory"),
])
def test_bad_update_options_are_refused_before_anything_runs(tmp_path, capsys, args, message,
                                                              monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(_test(tmp_path / "r", *args))
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert list(tmp_path.iterdir()) == []
