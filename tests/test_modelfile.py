"""Tests of the JSON model file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ebs_surrogate.errors import DataError, ModelFileError
from ebs_surrogate.identification.modelfile import dumps_model, load_model, save_model
from tests.test_narx import dynamic_model


def test_save_load_roundtrip_exact(tmp_path):
    model = dynamic_model(2)
    path = save_model(model, tmp_path / "m.json")
    back = load_model(path)
    assert dumps_model(back) == path.read_text()
    assert np.array_equal(back.params.consequents, model.params.consequents)
    assert back.structure == model.structure
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]  # no temp file left


def test_same_model_same_bytes(tmp_path):
    a = save_model(dynamic_model(1), tmp_path / "a.json").read_bytes()
    b = save_model(dynamic_model(1), tmp_path / "b.json").read_bytes()
    assert a == b


def test_truncated_file(tmp_path):
    text = dumps_model(dynamic_model())
    path = tmp_path / "t.json"
    path.write_text(text[: len(text) // 2])
    with pytest.raises(ModelFileError, match=r"t\.json: not a valid model file.*truncated"):
        load_model(path)


def test_tampered_shapes(tmp_path):
    doc = json.loads(dumps_model(dynamic_model()))
    doc["canfis"]["consequents"] = doc["canfis"]["consequents"][:-1]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match=r"bad\.json: .*consequents"):
        load_model(path)


def test_other_version(tmp_path):
    doc = json.loads(dumps_model(dynamic_model()))
    doc["version"] = 4
    path = tmp_path / "v4.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match=r"v4\.json: `version` is 4"):
        load_model(path)


def test_missing_and_empty(tmp_path):
    with pytest.raises(ModelFileError, match="not found"):
        load_model(tmp_path / "nope.json")
    (tmp_path / "e.json").write_text("")
    with pytest.raises(ModelFileError, match="empty"):
        load_model(tmp_path / "e.json")


def test_failed_write_keeps_old_file(tmp_path, monkeypatch):
    path = save_model(dynamic_model(1), tmp_path / "m.json")
    before = path.read_bytes()
    import ebs_surrogate.fileio as fileio

    def failing_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fileio.os, "replace", failing_replace)
    with pytest.raises(DataError, match=r"cannot write .*m\.json: No space left on device"):
        save_model(dynamic_model(2), path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]
