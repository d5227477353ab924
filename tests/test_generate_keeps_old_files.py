"""``generate`` writes its files as one set: a refused, failed or interrupted run leaves the
folder as it was (the previous run's files untouched, no temporary files), a finished one
replaces them all, the manifest last."""

from __future__ import annotations

import errno
import json
import os
import signal
from pathlib import Path

import pytest

from ebs_surrogate.data import read_csv
from ebs_surrogate.interrupts import Terminated

from .test_cli import assert_one_line_error, run

OLD = {"train.csv": "old train\n", "steps.csv": "old steps\n", "val1.csv": "old val1\n",
       "val2.csv": "old val2\n", "manifest.json": '{"old": true}\n', "notes.txt": "mine\n"}


@pytest.fixture
def short_sets(monkeypatch, short_dir: Path) -> None:
    """``generate`` makes train, steps, val1 and val2 (four short CSVs, then the manifest)."""
    import ebs_surrogate.plant as plant

    ds = read_csv(short_dir / "val1.csv")
    monkeypatch.setattr(plant, "generate_default",
                        lambda seed: {"train": ds, "val1": ds, "val2": ds})
    monkeypatch.setattr(plant, "generate_steps", lambda seed: ds)


@pytest.fixture
def python_sigint():
    """Python's own SIGINT handler for the test: a suite started in the background (``nohup
    pytest &``) inherits SIGINT ignored, which the command line respects, so Ctrl-C would
    not reach it there at all."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def old_folder(path: Path) -> Path:
    path.mkdir()
    for name, text in OLD.items():
        (path / name).write_text(text)
    return path


def contents(path: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(path.iterdir())}


class _FailingWrites:
    """What ``os.fdopen`` returns for the file that fails: every write raises ``exc``."""

    def __init__(self, fh, exc: BaseException):
        self._fh, self._exc = fh, exc

    def write(self, text: str) -> int:
        raise self._exc

    def __enter__(self):
        return self

    def __exit__(self, *exc_info) -> None:
        self._fh.close()


def fail_file(monkeypatch, n: int, exc: BaseException) -> None:
    """The ``n``-th file opened for writing (from 1) fails with ``exc`` when written."""
    real = os.fdopen
    opened = []

    def fdopen(fd, *args, **kwargs):
        fh = real(fd, *args, **kwargs)
        opened.append(fd)
        return _FailingWrites(fh, exc) if len(opened) == n else fh

    monkeypatch.setattr(os, "fdopen", fdopen)


def test_a_directory_in_the_way_is_refused_before_anything_is_written(
        tmp_path, capsys, short_sets):
    out = tmp_path / "gz"
    (out / "val2.csv").mkdir(parents=True)
    (out / "train.csv").write_text("old\n")
    code, _, err = run(capsys, "generate", "--out", str(out))
    assert_one_line_error(code, err, f"cannot write {out / 'val2.csv'}: is a directory")
    assert contents(out / "val2.csv") == {}
    assert sorted(p.name for p in out.iterdir()) == ["train.csv", "val2.csv"]
    assert (out / "train.csv").read_text() == "old\n"


@pytest.mark.parametrize("n", [1, 2, 4, 5])  # the first, a middle, the last CSV, the manifest
def test_a_full_disk_keeps_the_previous_files(tmp_path, capsys, monkeypatch, short_sets, n):
    out = old_folder(tmp_path / "data")
    fail_file(monkeypatch, n, OSError(errno.ENOSPC, "No space left on device"))
    code, _, err = run(capsys, "generate", "--out", str(out))
    assert_one_line_error(code, err, "cannot write", "No space left on device")
    assert contents(out) == OLD  # every old file as it was, no temporary file left


@pytest.mark.parametrize(("exc", "exit_code"), [(KeyboardInterrupt(), 130), (Terminated(), 143)])
def test_an_interrupt_keeps_the_previous_files(tmp_path, capsys, monkeypatch, short_sets,
                                               exc, exit_code):
    out = old_folder(tmp_path / "data")
    fail_file(monkeypatch, 3, exc)
    code, _, _ = run(capsys, "generate", "--out", str(out))
    assert code == exit_code
    assert contents(out) == OLD


def test_a_failed_run_leaves_no_folder_it_made(tmp_path, capsys, monkeypatch, short_sets):
    fail_file(monkeypatch, 5, OSError(errno.ENOSPC, "No space left on device"))
    code, _, err = run(capsys, "generate", "--out", str(tmp_path / "new" / "data"))
    assert_one_line_error(code, err, "No space left on device")
    assert not (tmp_path / "new").exists()


def test_an_interrupt_while_the_files_are_renamed_waits_for_the_whole_set(
        tmp_path, capsys, monkeypatch, short_sets, python_sigint):
    # Ctrl-C after the first file is in place: the others follow before it ends the command.
    out = old_folder(tmp_path / "data")
    real = os.replace
    renamed: list[str] = []

    def replace(src, dst):
        real(src, dst)
        renamed.append(Path(dst).name)
        if len(renamed) == 1:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(os, "replace", replace)
    code, _, _ = run(capsys, "generate", "--out", str(out))
    assert code == 130
    assert renamed == ["train.csv", "steps.csv", "val1.csv", "val2.csv", "manifest.json"]
    files = json.loads((out / "manifest.json").read_text())["files"]
    assert sorted(files) == ["steps.csv", "train.csv", "val1.csv", "val2.csv"]
    assert all((out / name).read_text() != OLD[name] for name in files)
    assert sorted(p.name for p in out.iterdir()) == sorted(OLD)


def test_a_finished_run_replaces_the_set_and_keeps_other_files(tmp_path, capsys, short_sets):
    out = old_folder(tmp_path / "data")
    (out / "val4.csv").write_text("of an ident run\n")
    code, _, err = run(capsys, "generate", "--out", str(out))
    assert code == 0
    assert "also holds val4.csv of an earlier run" in err
    new = contents(out)
    assert new["notes.txt"] == OLD["notes.txt"] and new["val4.csv"] == "of an ident run\n"
    assert all(new[name] != OLD[name] for name in OLD if name != "notes.txt")
    assert sorted(new) == sorted([*OLD, "val4.csv"])


@pytest.mark.parametrize("where", ["data", "data/new"])
def test_a_read_only_folder_is_refused_before_anything_is_written(tmp_path, capsys, monkeypatch,
                                                                  short_sets, where):
    # As a user without write permission sees it (the tests may run as root, who has it).
    out = old_folder(tmp_path / "data")
    real = os.access
    monkeypatch.setattr(os, "access", lambda path, mode, **kw: (
        False if Path(path) == out and mode & os.W_OK else real(path, mode, **kw)))
    code, _, err = run(capsys, "generate", "--out", str(tmp_path / where))
    what = "directory not writable" if where == "data" else f"{out} is not writable"
    assert_one_line_error(code, err, what)
    assert contents(out) == OLD
