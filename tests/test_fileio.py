"""Atomic writes: what they do to links, devices, permissions and a full disk."""

from __future__ import annotations

import errno
import os
import stat
import threading
from pathlib import Path

import pytest

from ebs_surrogate.errors import DataError
from ebs_surrogate.fileio import atomic_open, atomic_write_text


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
