"""Tampered model files: each is refused with one line naming the file and the field."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.errors import DataError, ModelFileError
from ebs_surrogate.identification.modelfile import dumps_model, load_model, save_model
from ebs_surrogate.identification.regressors import make_structure
from ebs_surrogate.runtime.model import MAX_CENTER_SPANS, MIN_WIDTH_SPANS
from ebs_surrogate.runtime.structure import MAX_LAG
from tests.test_narx import dynamic_model

Edit = Callable[[dict[str, Any]], None]


def _doc() -> dict[str, Any]:
    return json.loads(dumps_model(dynamic_model(3)))


def _set(*path: Any) -> Edit:
    """An edit setting ``doc[path[0]]...[path[-2]] = path[-1]``."""
    *keys, value = path

    def edit(doc: dict[str, Any]) -> None:
        node = doc
        for key in keys[:-1]:
            node = node[key]
        node[keys[-1]] = value
    return edit


def _drop(key: str) -> Edit:
    return lambda doc: doc.pop(key) and None


def _fill(where: str, value: float) -> Edit:
    def edit(doc: dict[str, Any]) -> None:
        doc["canfis"][where] = [[value] * len(row) for row in doc["canfis"][where]]
    return edit


def _plus(part: dict[str, Any]) -> Edit:
    return _set("structure", "terms", 0, "plus", [part])


def _range_equal(doc: dict[str, Any]) -> None:
    doc["training_range"]["upper"][1] = doc["training_range"]["lower"][1]


CASES: list[tuple[str, Edit, str]] = [
    # H1: lags beyond MAX_LAG, in a term and in a part of a combined term
    ("lag_huge", _set("structure", "terms", 0, "lag", 1_000_000_000),
     r"`structure\.terms\[0\]\.lag` must be an integer from 1 to 10000"),
    ("lag_max_plus_1", _set("structure", "terms", 2, "lag", MAX_LAG + 1),
     r"`structure\.terms\[2\]\.lag` must be an integer from 1 to 10000"),
    ("plus_lag_huge", _plus({"signal": "y1", "lag": 10**9, "gain": 1.0}),
     r"`structure\.terms\[0\]\.plus\[0\]\.lag` must be an integer"),
    # M1: widths and centres
    ("log_width_m1000", _set("canfis", "log_widths", 0, 1, -1000.0),
     r"`canfis\.log_widths\[0\]\[1\]` is -1000\.0: width 0 is not"),
    ("log_width_p1000", _set("canfis", "log_widths", 0, 1, 1000.0),
     r"`canfis\.log_widths\[0\]\[1\]` is 1000\.0: width inf is not a finite"),
    ("log_width_m50_all", _fill("log_widths", -50.0), r"`canfis\.log_widths\[0\]\[0\]` is -50"),
    ("center_1e300", _set("canfis", "centers", 0, 0, 1e300),
     r"`canfis\.centers\[0\]\[0\]` is 1e\+300: more than 1000 times"),
    ("arx_center_far", _set("arx", "centers", 1, 0, 2.0e4),
     r"`arx\.centers\[1\]\[0\]`"),
    # M2: the ARX and the output range of a version-3 file
    ("arx_null", _set("arx", None), r"`arx` is null"),
    ("arx_missing", _drop("arx"), r"missing field\(s\): arx"),
    ("output_range_null", _set("output_range", None), r"`output_range` is null"),
    ("output_range_missing", _drop("output_range"), r"missing field\(s\): output_range"),
    # M3
    ("terms_dict", _set("structure", "terms", {"a": 1}),
     r"`structure\.terms` must be a list of terms, got dict"),
    # M4: types
    ("sample_time_bool", _set("sample_time", True), r"`sample_time` must be a number, got True"),
    ("sample_time_str", _set("sample_time", "0.01"), r"`sample_time` must be a number"),
    ("sample_time_tiny", _set("sample_time", 1e-300), r"`sample_time` must be from 1e-09 to"),
    ("sample_time_huge", _set("sample_time", 1e7), r"`sample_time` must be from"),
    ("guard_margin_str", _set("guard_margin", "0.5"), r"`guard_margin` must be a number"),
    ("state_margin_bool", _set("state_margin", False), r"`state_margin` must be a number"),
    ("lag_str", _set("structure", "terms", 1, "lag", "1"), r"`structure\.terms\[1\]\.lag`"),
    ("lag_float", _set("structure", "terms", 1, "lag", 1.5), r"`structure\.terms\[1\]\.lag`"),
    ("lag_bool", _set("structure", "terms", 1, "lag", True), r"`structure\.terms\[1\]\.lag`"),
    ("gain_str", _plus({"signal": "y1", "lag": 1, "gain": "2"}),
     r"`structure\.terms\[0\]\.plus\[0\]\.gain` must be a finite number"),
    ("name_number", _set("name", 5), r"`name` must be a string, got 5"),
    ("description_list", _set("description", []), r"`description` must be a string"),
    ("unit_number", _set("units", "u", 5), r"`units\.u` must be a string, got 5"),
    ("signal_number", _set("structure", "inputs", 0, 7),
     r"`structure\.inputs\[0\]` must be a non-empty string"),
    ("version_float", _set("version", 3.0), r"`version` is 3\.0"),
    # M6
    ("range_equal", _range_equal, r"`training_range` of term 1 `u\(k-2\)` is empty"),
    # L1: every message names the field
    ("nan_initial_output", _set("initial_outputs", 0, float("nan")),
     r"`initial_outputs\[0\]` is NaN, not a number JSON allows"),
    ("inf_training_upper", _set("training_range", "upper", 2, float("inf")),
     r"`training_range\.upper\[2\]` is Infinity, not a number JSON allows"),
    ("null_training_lower", _set("training_range", "lower", 0, None),
     r"`training_range\.lower\[0\]` must be a number, got null"),
    ("str_training_lower", _set("training_range", "lower", 0, "x"),
     r"`training_range\.lower\[0\]` must be a number, got str"),
    ("metrics_null", _set("metrics", None), r"`metrics` must be a JSON object, got null"),
    ("provenance_null", _set("provenance", None), r"`provenance` must be a JSON object"),
    ("units_list", _set("units", []), r"`units` must be a JSON object, got list"),
    ("metrics_str", _set("metrics", "x"), r"`metrics` must be a JSON object, got str"),
    ("units_unknown_signal", _set("units", "zz", "bar"), r"`units` names `zz`"),
    # what no FMU model description (XML 1.0) can hold: export failed with a parser message
    ("description_control", _set("description", "a\x00b"),
     r"`description` contains the control character '\\x00'"),
    ("unit_control", _set("units", "u", "b\x1bar"),
     r"`units\.u` contains the control character '\\x1b'"),
    # L2: unknown keys everywhere, missing keys of a version-3 file
    ("top_key", _set("bogus", 1), r"unknown field\(s\) 'bogus'"),
    ("structure_key", _set("structure", "bogus", 1), r"`structure` has unknown key\(s\) 'bogus'"),
    ("term_key", _set("structure", "terms", 3, "scale", 2.0),
     r"`structure\.terms\[3\]` has unknown key\(s\) 'scale'"),
    ("plus_key", _plus({"signal": "y1", "lag": 1, "gain": 1.0, "x": 0}),
     r"`structure\.terms\[0\]\.plus\[0\]` has unknown key\(s\) 'x'"),
    ("arx_key", _set("arx", "bogus", 1), r"`arx`: CANFIS parameters have unknown keys"),
    ("range_key", _set("training_range", "mid", [0.0]), r"`training_range` must be a JSON object"),
    ("missing_guard_margin", _drop("guard_margin"), r"missing field\(s\): guard_margin"),
    ("missing_units", _drop("units"), r"missing field\(s\): units"),
    ("missing_output_limits", _drop("output_limits"), r"missing field\(s\): output_limits"),
]


@pytest.mark.parametrize(("edit", "match"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_tampered_file_is_refused_naming_the_field(tmp_path: Path, edit: Edit,
                                                   match: str) -> None:
    doc = _doc()
    edit(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    text = str(info.value)
    assert text.startswith(f"{path}: ") and "\n" not in text
    assert re.search(match, text), text


def test_deep_nesting_and_duplicate_keys_are_one_line_errors(tmp_path: Path) -> None:
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000)
    with pytest.raises(ModelFileError, match=r"deep\.json: .*nested too deeply"):
        load_model(deep)
    text = dumps_model(dynamic_model(3))
    dup = tmp_path / "dup.json"
    dup.write_text(text.replace('"sample_time": 0.001,', '"sample_time": 0.001,\n '
                                '"sample_time": 1.0,'))
    with pytest.raises(ModelFileError, match=r"key 'sample_time' appears twice"):
        load_model(dup)


def test_bounds_leave_what_training_gives(tmp_path: Path) -> None:
    """The refused values are far beyond a trained model's: a width at the trainer's floor,
    a centre a few spans out and the largest lag still load."""
    doc = _doc()
    span = doc["training_range"]["upper"][0] - doc["training_range"]["lower"][0]
    doc["canfis"]["log_widths"][0][0] = float(np.log(1e-3 * span))  # min_width_fraction
    doc["canfis"]["centers"][0][1] = doc["training_range"]["upper"][0] + 1.2 * span
    doc["structure"]["terms"][1]["lag"] = MAX_LAG
    path = tmp_path / "edge.json"
    path.write_text(json.dumps(doc))
    model = load_model(path)
    assert model.structure.max_lag == MAX_LAG
    assert MIN_WIDTH_SPANS < 1e-3 and MAX_CENTER_SPANS >= 100


def test_older_versions_keep_their_optional_fields(tmp_path: Path) -> None:
    """A version-2 file may lack the ARX, the output range and the fields with defaults."""
    doc = _doc()
    doc["version"] = 2
    for key in ("arx", "output_range", "output_limits", "units", "metrics", "provenance",
                "description", "guard_margin", "state_margin"):
        doc.pop(key)
    path = tmp_path / "v2.json"
    path.write_text(json.dumps(doc))
    model = load_model(path)
    assert model.arx is None and model.output_lower is None


def test_a_model_without_arx_is_not_written(tmp_path: Path) -> None:
    import dataclasses

    model = dataclasses.replace(dynamic_model(3), arx=None)
    with pytest.raises(ModelFileError, match=r"model 'dyn' lacks an ARX baseline"):
        save_model(model, tmp_path / "m.json")
    assert list(tmp_path.iterdir()) == []


def test_a_structure_refuses_a_lag_beyond_the_maximum() -> None:
    with pytest.raises(DataError, match="at most 10000 samples"):
        make_structure(["u"], ["y"], [1, MAX_LAG + 1])
    assert make_structure(["u"], ["y"], [MAX_LAG]).max_lag == MAX_LAG


@pytest.mark.parametrize("command", ["evaluate", "predict", "export"])
def test_cli_refuses_a_huge_lag_without_traceback_or_output(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str) -> None:
    doc = _doc()
    doc["structure"]["terms"][0]["lag"] = 1_000_000_000
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    data = tmp_path / "d.csv"
    data.write_text("time,u,y1,y2\n" + "".join(f"{k * 0.001},0.1,0.0,0.0\n" for k in range(50)))
    out = tmp_path / "out.x"
    args = {"evaluate": ["evaluate", str(bad), str(data), "--json", str(out)],
            "predict": ["predict", str(bad), str(data), "--out", str(out)],
            "export": ["export", str(bad), "--out", str(out)]}[command]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "structure.terms[0].lag" in err
    assert len([line for line in err.splitlines() if line.strip()]) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json", "d.csv"]


def test_a_unit_that_is_not_one_of_its_signal_is_refused(tmp_path: Path) -> None:
    """A pressure in furlongs loaded and exported; closed-loop refused the FMU later, and
    evaluate blamed the data file."""
    from tests.models import actuator_model

    doc = json.loads(dumps_model(actuator_model()))
    doc["units"]["actuator_pressure"] = "furlongs"
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match=r"`units\.actuator_pressure` is `furlongs`, not a "
                       r"unit of actuator_pressure \(in bar, or one exactly convertible"):
        load_model(path)
    doc["units"]["actuator_pressure"] = "MPa"  # exactly convertible: a model of MPa data
    path.write_text(json.dumps(doc))
    assert load_model(path).units["actuator_pressure"] == "MPa"
