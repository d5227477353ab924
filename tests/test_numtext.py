"""Numbers on the command line are plain ASCII decimals: ``1_0`` is not 10.

``int()`` and ``float()`` read ``1_0`` as 10 and ``٣`` (Arabic-Indic three) as 3, so
``--seed 1_0`` trained, generated or ran with seed 10 without a word.
"""

from __future__ import annotations

import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.numtext import parse_float, parse_int


@pytest.mark.parametrize("text, value", [("0", 0), ("17", 17), ("-3", -3), ("+4", 4),
                                         (" 5 ", 5)])
def test_parse_int_reads_plain_integers(text, value):
    assert parse_int(text) == value


@pytest.mark.parametrize("text", ["1_0", "\u0663", "1.0", "", "ten", "1e3", "\uff11"])
def test_parse_int_refuses_the_rest_naming_the_text(text):
    with pytest.raises(ValueError, match="expected an integer, got"):
        parse_int(text)


@pytest.mark.parametrize("text, value", [("0.001", 0.001), ("1e-3", 0.001), ("-2", -2.0),
                                         (".5", 0.5)])
def test_parse_float_reads_plain_numbers(text, value):
    assert parse_float(text) == value


@pytest.mark.parametrize("text", ["0.00_1", "1_000", "\u0661.5", "one"])
def test_parse_float_refuses_the_rest(text):
    with pytest.raises(ValueError, match="expected seconds, got"):
        parse_float(text, "seconds")


@pytest.mark.parametrize("argv, option", [
    (["generate", "--seed", "1_0"], "--seed"),
    (["train", "--preset", "actuator", "--data", "x.csv", "--max-iter", "1_0"], "--max-iter"),
    (["train", "--preset", "actuator", "--data", "x.csv", "--sample-time", "0.00_1"],
     "--sample-time"),
    (["train", "--data", "x.csv", "--mfs", "2,\u0663"], "--mfs"),
    (["closed-loop", "--plant", "physics", "step_small", "--timeout", "1_0"], "--timeout"),
    (["fidelity", "--plant", "physics", "--seed", "\u0663"], "--seed"),
    (["conformance", "x.fmu", "--episodes", "1_0"], "--episodes"),
    (["demo", "--seed", "1_0"], "--seed"),
])
def test_command_line_refuses_digit_separators_and_other_scripts(argv, option, tmp_path,
                                                                 capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--out", str(out)] if argv[0] != "conformance" else argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert f"argument {option}: expected" in err and err.count("\n") == 1, err
    assert "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []
