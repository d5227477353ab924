"""Hand-edited model files the loader used to accept, each failing later (a traceback, a
message naming neither file nor field, a silently different model): now refused on load with
one line naming the file and the field, exit 2, and no output written."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.identification.modelfile import dumps_model
from tests.test_narx import dynamic_model


def _doc() -> dict[str, Any]:
    return json.loads(dumps_model(dynamic_model(3)))


def _data(folder: Path) -> Path:
    data = folder / "d.csv"
    data.write_text("time,u,y1,y2\n"
                    + "".join(f"{k * 0.001},{0.1 * (k % 7)},0.0,0.0\n" for k in range(50)))
    return data


def _refused(capsys: pytest.CaptureFixture[str], args: list[str], path: Path,
             field: str) -> str:
    """Run ``args``; assert exit 2 with one line naming ``path`` and ``field``."""
    assert main(args) == 2
    captured = capsys.readouterr()
    err = captured.err
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err and len(lines) == 1, err
    assert str(path) in lines[0] and field in lines[0], lines[0]
    assert "WARNING" not in captured.out
    return lines[0]


def _write(folder: Path, doc: dict[str, Any], name: str = "bad.json") -> Path:
    path = folder / name
    path.write_text(json.dumps(doc))
    return path


# -- text no model description (XML 1.0, UTF-8) can hold ---------------------------------------

def _set_name(doc: dict[str, Any], text: str) -> None:
    doc["name"] = text


def _set_description(doc: dict[str, Any], text: str) -> None:
    doc["description"] = text


def _set_unit(doc: dict[str, Any], text: str) -> None:
    doc["units"]["u"] = text


def _set_signal(doc: dict[str, Any], text: str) -> None:
    doc["structure"]["inputs"][0] = text


def _set_version_text(doc: dict[str, Any], text: str) -> None:
    doc["provenance"]["package_version"] = text


TEXT_FIELDS = [("name", _set_name), ("description", _set_description), ("units.u", _set_unit),
               ("structure.inputs[0]", _set_signal),
               ("provenance.package_version", _set_version_text)]


@pytest.mark.parametrize("bad", ["\ud800x", "a\udfffb", "x\uffff"])
@pytest.mark.parametrize(("field", "edit"), TEXT_FIELDS, ids=[f for f, _ in TEXT_FIELDS])
def test_text_that_is_not_utf8_or_xml_is_refused(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str],
                                                 field: str, edit: Any, bad: str) -> None:
    """A lone surrogate loaded; evaluate then ended in a UnicodeEncodeError traceback, export
    in a parser message naming neither file nor field (native export: a traceback)."""
    doc = _doc()
    edit(doc, bad)
    path = _write(tmp_path, doc)
    data = _data(tmp_path)
    line = _refused(capsys, ["evaluate", str(path), str(data)], path, f"`{field}`")
    assert "surrogate" in line or "XML 1.0" in line
    fmu = tmp_path / "m.fmu"
    fmu.write_bytes(b"an FMU exported before")
    for runtime in ("pythonfmu", "native"):
        _refused(capsys, ["export", str(path), "--runtime", runtime, "--out", str(fmu)], path,
                 f"`{field}`")
        assert fmu.read_bytes() == b"an FMU exported before"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json", "d.csv", "m.fmu"]


def test_text_fields_keep_what_training_writes(tmp_path: Path) -> None:
    """Non-ASCII text (a degree sign, an em dash, an emoji) and a description's line breaks
    and tabs still load."""
    from ebs_surrogate.identification.modelfile import load_model

    doc = _doc()
    doc["description"] = "line one\n\tline two \u2014 80 \u00b0C \U0001f600"
    doc["name"] = "dyn \u00e9"
    assert load_model(_write(tmp_path, doc)).description == doc["description"]


# -- metrics: the fields evaluate reads back ----------------------------------------------------

def _metrics_doc(**fields: Any) -> dict[str, Any]:
    doc = _doc()
    doc["metrics"] = {"training": [], "validation": [], **fields}
    return doc


METRICS_CASES = [
    ("model_verdicts_int", {"model_verdicts": 5}, "metrics.model_verdicts"),
    ("model_verdicts_null", {"model_verdicts": None}, "metrics.model_verdicts"),
    ("model_verdicts_str", {"model_verdicts": "abc"}, "metrics.model_verdicts"),
    ("model_verdicts_number_in", {"model_verdicts": ["ok", 3]}, "metrics.model_verdicts[1]"),
    ("verdicts_int", {"verdicts": 7}, "metrics.verdicts"),
    ("verdicts_dict", {"verdicts": {"a": 1}}, "metrics.verdicts"),
    ("check_str", {"closed_loop_check": "x"}, "metrics.closed_loop_check"),
    ("check_null", {"closed_loop_check": None}, "metrics.closed_loop_check"),
    ("check_verdicts_int", {"closed_loop_check": {"verdicts": 1}},
     "metrics.closed_loop_check.verdicts"),
    ("model_verdicts_surrogate", {"model_verdicts": ["a\ud800"]}, "metrics.model_verdicts[0]"),
]


@pytest.mark.parametrize(("fields", "field"), [c[1:] for c in METRICS_CASES],
                         ids=[c[0] for c in METRICS_CASES])
def test_metrics_of_the_wrong_type_are_refused(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str],
                                               fields: dict[str, Any], field: str) -> None:
    """evaluate ended in a TypeError or AttributeError traceback (exit 1), or printed one
    WARNING line per character of a string."""
    path = _write(tmp_path, _metrics_doc(**fields))
    out = tmp_path / "report.json"
    _refused(capsys, ["evaluate", str(path), str(_data(tmp_path)), "--json", str(out)], path,
             f"`{field}`")
    assert not out.exists()


def test_metrics_as_training_writes_them_still_load(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """Lists of verdicts (empty or not), a closed-loop check with and without verdicts, a
    version-2 file with its verdicts only among ``verdicts``: evaluate prints them."""
    doc = _metrics_doc(model_verdicts=["the model is fine"], verdicts=[],
                       closed_loop_check={"runs": 3, "verdicts": []})
    assert main(["evaluate", str(_write(tmp_path, doc)), str(_data(tmp_path))]) == 0
    assert "WARNING: the model is fine" in capsys.readouterr().out
    doc = _metrics_doc(verdicts=["training KEPT a term", "other"],
                       closed_loop_check={"verdicts": ["the check found x"]})
    assert main(["evaluate", str(_write(tmp_path, doc)), str(_data(tmp_path))]) == 0
    out = capsys.readouterr().out
    assert "WARNING: training KEPT a term" in out and "WARNING: the check found x" in out
    assert "WARNING: other" not in out


@pytest.mark.parametrize(("token", "what"), [("NaN", "not a number JSON allows"),
                                             ("-Infinity", "not a number JSON allows"),
                                             ("1e400", "beyond the largest double")])
@pytest.mark.parametrize("where", ["metrics", "provenance", "sample_time"])
def test_nan_infinity_and_overflow_are_refused(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str],
                                               token: str, what: str, where: str) -> None:
    """json.loads read NaN, Infinity and 1e400 (as infinity): inside ``metrics`` they
    loaded, the way fileio.read_json refuses them did not apply to model files."""
    doc = _doc()
    if where == "sample_time":
        doc["sample_time"] = "@"
        field = "sample_time"
    else:
        doc[where]["x"] = [1, {"y": "@"}]
        field = f"{where}.x[1].y"
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc).replace('"@"', token))
    line = _refused(capsys, ["evaluate", str(path), str(_data(tmp_path))], path, f"`{field}`")
    assert f"is {token}, {what}" in line


# -- a version that does not match the fields ---------------------------------------------------

V1_KEYS = ("format", "version", "name", "description", "sample_time", "structure", "units",
           "canfis", "training_range", "initial_outputs", "metrics", "provenance")


@pytest.mark.parametrize(("version", "key"), [
    (2, "output_limits"), (1, "output_limits"), (1, "output_range"), (1, "arx"),
    (1, "guard_margin"), (1, "state_margin")])
def test_a_field_newer_than_the_version_is_refused(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str],
                                                   version: int, key: str) -> None:
    """`"version": 2` on a version-3 file dropped its output limits without a word (predict
    exit 0, other results); `"version": 1` ignored the output range."""
    doc = {k: v for k, v in _doc().items()
           if k in V1_KEYS or k == key or (version == 2 and k != "output_limits")}
    doc["version"] = version
    path = _write(tmp_path, doc)
    out = tmp_path / "p.csv"
    line = _refused(capsys, ["predict", str(path), str(_data(tmp_path)), "--out", str(out)],
                    path, f"`{key}`")
    assert f"version-{version} file" in line
    assert not out.exists()


@pytest.mark.parametrize("version", [1, 2])
def test_files_of_earlier_versions_still_load(tmp_path: Path, version: int) -> None:
    """A version-1 file has none of the later fields; a version-2 file every one but the output
    limits, or only those of version 1."""
    from ebs_surrogate.identification.modelfile import load_model

    full = _doc()
    doc = {k: v for k, v in full.items() if k in V1_KEYS}
    doc["version"] = version
    model = load_model(_write(tmp_path, doc))
    assert model.output_lower is None and model.arx is None and model.output_limits is None
    if version == 2:
        doc = {k: v for k, v in full.items() if k != "output_limits"}
        doc["version"] = 2
        model = load_model(_write(tmp_path, doc))
        assert model.output_lower is not None and model.arx is not None


# -- training ranges too narrow (subnormal) or too wide for the doubles ------------------------

def _narrow_term(doc: dict[str, Any], lo: float, hi: float, log_width: float | None = None
                 ) -> None:
    """Term 0's training range ``lo`` to ``hi``, its MF centres at ``lo``."""
    doc["training_range"]["lower"][0] = lo
    doc["training_range"]["upper"][0] = hi
    for key in ("canfis", "arx"):
        doc[key]["centers"][0] = [lo] * len(doc[key]["centers"][0])
        if log_width is not None:
            doc[key]["log_widths"][0] = [log_width] * len(doc[key]["log_widths"][0])


@pytest.mark.parametrize(("lo", "hi", "log_width"), [
    (0.0, 5e-324, None), (0.0, 5e-324, -1e6), (0.0, 1e-300, None), (-1e308, 1e308, None)],
    ids=["subnormal", "subnormal_narrow_mfs", "tiny", "overflowing"])
def test_a_training_range_outside_the_doubles_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], lo: float, hi: float,
        log_width: float | None) -> None:
    """A subnormal range (0 to 5e-324) loaded, then evaluate ended in an OverflowError
    traceback; with MF widths of exp(-1e6) too (1e-5 times the span underflowed to 0) the
    native export ended in `ValueError: a model constant is NaN`."""
    doc = _doc()
    _narrow_term(doc, lo, hi, log_width)
    path = _write(tmp_path, doc)
    line = _refused(capsys, ["evaluate", str(path), str(_data(tmp_path))], path,
                    "`training_range` of term 0 `u(k-1)`")
    assert "spans" in line
    fmu = tmp_path / "m.fmu"
    _refused(capsys, ["export", str(path), "--runtime", "native", "--out", str(fmu)], path,
             "`training_range` of term 0")
    assert not fmu.exists()


def test_narrow_ranges_training_can_give_still_load(tmp_path: Path) -> None:
    """Ranges of a few doubles at an offset, and a small one near zero, load."""
    from ebs_surrogate.identification.modelfile import load_model

    for lo, hi in ((1e5, 1e5 + 1e-10), (1.0, 1.0 + 2**-52), (0.0, 1e-150)):
        doc = _doc()
        _narrow_term(doc, lo, hi, float(np.log(1e-3 * (hi - lo))))
        model = load_model(_write(tmp_path, doc))
        assert model.upper[0] - model.lower[0] == hi - lo


def test_an_output_range_beyond_the_doubles_is_refused(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    """An output range of -1e308 to 1e308 spans infinity: with a guard margin of 0 the guard's
    bounds were NaN (0 times infinity)."""
    doc = _doc()
    doc["output_range"] = {"lower": [-1e308, -1.0], "upper": [1e308, 1.0]}
    doc["guard_margin"] = 0.0
    path = _write(tmp_path, doc)
    _refused(capsys, ["export", str(path), "--runtime", "native", "--out",
                      str(tmp_path / "m.fmu")], path, "`output_range` of `y1`")


def test_a_nan_constant_in_the_native_export_is_one_line(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str],
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    """Should a constant still come out NaN, the native export says so in one line (exit 2)
    instead of a ValueError traceback, and writes nothing."""
    import ebs_surrogate.fmu.native_export as native_export
    from ebs_surrogate.fmu.native_codegen import c_double

    def nan_constant(*args: Any, **kwargs: Any) -> dict[str, str]:
        return {"ebs_model.c": c_double(float("nan"))}

    monkeypatch.setattr(native_export, "generate_model_sources", nan_constant)
    path = _write(tmp_path, _doc(), "m.json")
    fmu = tmp_path / "m.fmu"
    line = _refused(capsys, ["export", str(path), "--runtime", "native", "--out", str(fmu)],
                    path, "a model constant is NaN")
    assert "cannot be exported" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_an_excursion_far_beyond_a_narrow_range_is_printed() -> None:
    """The digits that tell an excursion's ends apart overflowed (OverflowError) when the
    record's extent over the range's span is beyond the doubles; they are capped instead."""
    from ebs_surrogate.cli.train import excursion_lines

    far = {"term": "u(k-1)", "min": -1e100, "max": 1e100, "lower": 0.0, "upper": 1e-250,
           "below": 0.5, "above": 0.5, "beyond": 1e300}
    [line] = excursion_lines({"data": "d.csv", "excursions": [far]})
    assert "trained on 0 to 1e-250" in line


# -- margins, initial outputs, booleans among the consequents ----------------------------------

def _set_consequent_true(doc: dict[str, Any]) -> None:
    doc["canfis"]["consequents"][1][0][1] = True


def _set_arx_consequent_false(doc: dict[str, Any]) -> None:
    doc["arx"]["consequents"][0][2][0] = False


@pytest.mark.parametrize(("edit", "field"), [
    (lambda doc: doc.update(guard_margin=1e308), "`guard_margin` is 1e+308"),
    (lambda doc: doc.update(state_margin=1e308), "`state_margin` is 1e+308"),
    (lambda doc: doc.update(guard_margin=100.5), "`guard_margin` is 100.5"),
    (lambda doc: doc.update(state_margin=-1.0), "`state_margin` is -1.0"),
    (lambda doc: doc["initial_outputs"].__setitem__(1, 1e300), "`initial_outputs[1]` is 1e+300"),
    (_set_consequent_true, "`canfis.consequents[1][0][1]` must be a number, got a boolean"),
    (_set_arx_consequent_false, "`arx.consequents[0][2][0]` must be a number, got a boolean"),
], ids=["guard_margin_huge", "state_margin_huge", "guard_margin_over", "state_margin_negative",
        "initial_output_huge", "consequent_true", "arx_consequent_false"])
def test_implausible_numbers_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                         recwarn: pytest.WarningsRecorder, edit: Any,
                                         field: str) -> None:
    """A margin of 1e308 loaded and printed numpy overflow warnings, an initial output of
    1e300 loaded, and ``true`` among the consequents was read as 1."""
    doc = _doc()
    edit(doc)
    path = _write(tmp_path, doc)
    _refused(capsys, ["predict", str(path), str(_data(tmp_path)), "--out",
                      str(tmp_path / "p.csv")], path, field)
    assert not (tmp_path / "p.csv").exists()
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_the_bounds_keep_what_training_writes(tmp_path: Path) -> None:
    """Margins of 0 and of 100 spans and initial outputs of 1e100 load; the bound on initial
    outputs is that on data values."""
    from ebs_surrogate.data.container import MAX_MAGNITUDE
    from ebs_surrogate.identification.modelfile import load_model
    from ebs_surrogate.runtime.model import MAX_VALUE

    assert MAX_VALUE == MAX_MAGNITUDE
    doc = _doc()
    doc.update(guard_margin=100.0, state_margin=0.0, initial_outputs=[1e100, -1e100])
    model = load_model(_write(tmp_path, doc))
    assert model.guard_margin == 100.0 and model.initial_outputs[0] == 1e100


def test_a_model_file_saved_with_a_byte_order_mark_loads(tmp_path: Path) -> None:
    """A model file opened and saved in a Windows editor starts with a UTF-8 byte order mark;
    it was refused ('Unexpected UTF-8 BOM') while a manifest with one was read."""
    from ebs_surrogate.identification.modelfile import load_model

    plain = _write(tmp_path, _doc(), "plain.json")
    marked = tmp_path / "marked.json"
    marked.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    assert dumps_model(load_model(marked)) == dumps_model(load_model(plain))
    data = _data(tmp_path)
    assert main(["evaluate", str(marked), str(data)]) == 0
