"""Atomic writes (links, devices, permissions, a full disk) and the reading of documents."""

from __future__ import annotations

import errno
import os
import stat
import threading
from pathlib import Path

import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.data import read_csv
from ebs_surrogate.errors import DataError, EbsError
from ebs_surrogate.fileio import atomic_open, atomic_write_text, read_json, read_toml
from ebs_surrogate.identification.modelfile import load_model


def test_a_link_is_followed_and_stays_a_link(tmp_path: Path) -> None:
    # os.replace onto the link replaced the link with a file and left its target as it was.
    target = tmp_path / "target.csv"
    target.write_text("old")
    link = tmp_path / "link.csv"
    link.symlink_to(target.name)
    atomic_write_text(link, "new")
    assert link.is_symlink() and target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.csv", "target.csv"]


def test_a_replaced_file_keeps_its_permissions(tmp_path: Path) -> None:
    out = tmp_path / "out.csv"
    out.write_text("old")
    out.chmod(0o600)
    atomic_write_text(out, "new")
    assert out.read_text() == "new" and stat.S_IMODE(out.stat().st_mode) == 0o600


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_a_target_that_is_not_a_regular_file_is_written_in_place(tmp_path: Path) -> None:
    # Renaming onto /dev/null (as root) replaced the machine's /dev/null with a file; a FIFO
    # stands in for a device here.
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    atomic_write_text(fifo, "through")
    reader.join(10)
    assert got == [b"through"] and stat.S_ISFIFO(fifo.stat().st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo"]


def test_a_folder_is_not_written(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    with pytest.raises(DataError, match=r"cannot write .*d: is a directory"):
        atomic_write_text(tmp_path / "d", "x")
    assert [p.name for p in tmp_path.iterdir()] == ["d"]


def test_a_failed_write_names_the_file_and_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "p.csv"
    out.write_text("kept")
    with pytest.raises(DataError, match=r"cannot write .*p\.csv: No space left on device"), \
            atomic_open(out) as fh:
        fh.write("x")  # type: ignore[call-overload]
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # what a full disk raises
    assert out.read_text() == "kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.csv"]


def test_an_error_about_another_file_is_passed_on(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError), atomic_open(tmp_path / "p.csv"):
        (tmp_path / "missing").read_text()
    assert list(tmp_path.iterdir()) == []


# -- documents: JSON and TOML files a user hands over --------------------------------------------

_DEEP = "[" * 100_000 + "]" * 100_000
_HUGE = "9" * 5000  # more digits than Python converts to an int


@pytest.mark.parametrize("text, expected", [
    ('{"metrics": {"a": 1, "a": 2}}', "key 'a' appears twice"),
    ('{"metrics": {"a": NaN}}', "NaN is not a number JSON allows"),
    ('{"metrics": {"a": -Infinity}}', "-Infinity is not a number JSON allows"),
    ('{"metrics": {"a": -1e400}}', "-1e400 is beyond the largest double"),  # json reads -inf
    ('{"x": ' + _DEEP + "}", "nested too deeply"),
    ('{"x": ' + _HUGE + "}", "invalid JSON: an integer of 5000 digits (at most 4300 can be"),
    ('{"x": 1', "invalid JSON at line 1 column 8"),
])
def test_read_json_refuses_what_is_not_plain_json(tmp_path: Path, text: str, expected: str):
    path = tmp_path / "b.json"
    path.write_text(text)
    with pytest.raises(DataError, match="^baseline b.json: ") as info:
        read_json(path, "baseline b.json", DataError)
    assert expected in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("text, expected", [
    ("x = " + _DEEP, "nested too deeply"),
    ("x = " + _HUGE, "an integer of 5000 digits (at most 4300 can be read)"),
])
def test_read_toml_refuses_what_the_parser_cannot_take(tmp_path: Path, text: str, expected: str):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(DataError, match="^scenario s.toml: malformed TOML: ") as info:
        read_toml(path, "scenario s.toml", DataError)
    assert expected in str(info.value)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_documents_and_data_files_must_be_regular_files(tmp_path: Path):
    # A FIFO hung the read, /dev/zero as a model file was read until memory ran out.
    fifo = tmp_path / "model.json"
    os.mkfifo(fifo)
    for read in (lambda: read_json(fifo, "x", DataError), lambda: load_model(fifo),
                 lambda: read_toml(fifo, "x", DataError), lambda: read_csv(fifo)):
        with pytest.raises(EbsError, match="not a regular file"):
            read()


def test_a_document_larger_than_the_cap_is_refused(tmp_path: Path, monkeypatch):
    import ebs_surrogate.fileio as fileio

    path = tmp_path / "m.json"
    path.write_text("{}" + " " * 100)
    monkeypatch.setattr(fileio, "MAX_DOCUMENT_BYTES", 64)
    with pytest.raises(DataError, match="102 bytes, more than the 64"):
        read_json(path, "x", DataError)


@pytest.mark.parametrize("doc", [_DEEP, '{"format": ' + _HUGE + "}"])
def test_the_cli_names_a_model_file_it_cannot_parse(tmp_path: Path, capsys, doc: str):
    model = tmp_path / "m.json"
    model.write_text(doc)
    data = tmp_path / "d.csv"
    data.write_text("time,x\n0,1\n0.001,2\n")
    assert main(["evaluate", str(model), str(data)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "m.json" in err and "Traceback" not in err


def test_the_cli_names_a_manifest_it_cannot_parse(tmp_path: Path, capsys):
    # A deeply nested manifest.json beside the data ended in a RecursionError traceback.
    (tmp_path / "manifest.json").write_text(_DEEP)
    data = tmp_path / "d.csv"
    data.write_text("time,x\n0,1\n0.001,2\n")
    assert main(["train", "--data", str(data), "--inputs", "x", "--outputs", "x",
                 "--out", str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "manifest.json: invalid JSON: nested too deeply" in err
