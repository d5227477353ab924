"""Parse, check and format data CSV files as raw arrays (no Dataset here).

Row numbers in messages count lines of the file from 1, the header being row 1.
"""

from __future__ import annotations

import re
from collections.abc import Collection
from pathlib import Path
from typing import NoReturn

import numpy as np

from ..errors import DataError
from .container import unusable_value
from .resampling import step_slack

__all__ = ["parse_csv", "parse_csv_header", "format_csv", "check_time_column"]

_CHUNK = 20_000  # rows formatted per string operation
_SHOW_NAMES = 8  # header names listed in a message
_SHOW_CHARS = 40  # characters of a cell or name quoted in a message
_COMMENT = ("a comment line (it starts with `#`); write the file without comments: names in "
            "row 1, numbers below")
_HEAD_BYTES = 1 << 20  # bytes looked at for a NUL before a file is read whole

#: Header names (lower case) of a time column spelt otherwise than ``time``: ``Time``,
#: ``timestamps``, ``time [s]``, ``Time (ms)``, ``time_s``.
_TIME_LIKE = re.compile(r"(time|timestamps?)(\s*(\[[^\]]*\]|\([^)]*\))|_(s|ms|us|ns|sec))?")


def _shown(text: str) -> str:
    """``text`` cut to :data:`_SHOW_CHARS` characters for a message (a binary file or a
    runaway cell must not be echoed to the terminal whole)."""
    return text if len(text) <= _SHOW_CHARS else text[:_SHOW_CHARS] + "..."


def _read_text(path: Path) -> str:
    try:
        if path.exists() and not (path.is_file() or path.is_dir()):
            # a FIFO would hang the read, /dev/zero would never end
            raise DataError(f"{path}: not a regular file, expected a CSV file")
        with open(path, "rb") as raw:  # a zero-filled file is refused before it is read whole
            head = raw.read(_HEAD_BYTES)
        if b"\x00" in head:
            _refuse_nul(path, head.index(b"\x00"))
        with open(path, encoding="utf-8-sig", newline="") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DataError(f"{path}: is a directory, expected a CSV file") from None
    except UnicodeDecodeError as exc:
        raise DataError(_not_utf8(path, head, exc.start)) from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror or exc})") from None
    nul = text.find("\x00")
    if nul >= 0:  # valid UTF-8, but no text: a zero-filled or binary file, or UTF-16 text
        bom = 3 if head.startswith(b"\xef\xbb\xbf") else 0
        _refuse_nul(path, bom + len(text[:nul].encode("utf-8")))
    return text


def _not_utf8(path: Path, head: bytes, start: int) -> str:
    """The message for a byte that is not UTF-8 at ``start`` of the decoded text (after any
    BOM): its offset in the file, its value and its row."""
    offset = start + (3 if head.startswith(b"\xef\xbb\xbf") else 0)
    try:
        with open(path, "rb") as raw:
            before = raw.read(offset + 1)
    except OSError:
        return f"{path}: not a UTF-8 text file (byte {offset})"
    row = before.count(b"\n") + 1 - (1 if before.endswith(b"\n") else 0)
    value = f"0x{before[offset]:02x} " if len(before) > offset else ""
    return (f"{path}: not a UTF-8 text file (byte {value}at byte {offset}, row {row}; "
            "Latin-1, Windows-1252 or UTF-16? save it as UTF-8)")


def _refuse_nul(path: Path, byte: int) -> NoReturn:
    raise DataError(f"{path}: not a text file (a NUL byte at byte {byte}; binary, zero-filled "
                    "or UTF-16?), expected a UTF-8 CSV file")


def _parse_header(path: Path, line: str, *, require_time: bool = True) -> list[str]:
    if "," not in line:
        words = line.split()
        spaced = len(words) > 1 and bool(_TIME_LIKE.fullmatch(words[0].lower()))
        for mark, name in ((";", "semicolons"), ("\t", "tabs"), (" ", "spaces")):
            if mark in line and (mark != " " or spaced):
                raise DataError(f"{path}: row 1: the columns are separated by {name}; write "
                                "the file with commas (and decimal points)")
    names = [cell.strip() for cell in line.split(",")]
    if any(name.startswith('"') for name in names):
        raise DataError(f"{path}: row 1: quoted names; write the file without quotes "
                        "(names and numbers as plain text)")
    for j, name in enumerate(names, start=1):
        if not name:
            hint = ""
            if j == len(names) > 1:
                hint = " (a comma at the end of the row: write the rows without it)"
            elif j == 1 and len(names) > 1 and names[1] == "time":
                hint = " (an index column, as pandas' to_csv writes: write it with index=False)"
            raise DataError(f"{path}: row 1: column {j} has an empty name{hint}")
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise DataError(f"{path}: row 1: duplicate column `{_shown(name)}`")
        seen.add(name)
    if "time" not in seen:
        for j, name in enumerate(names, start=1):
            if _TIME_LIKE.fullmatch(name.lower()):
                # read as a signal with --sample-time, its stamps (gaps, jitter) would be lost
                raise DataError(
                    f"{path}: row 1: column {j} `{_shown(name)}` looks like the time column; "
                    "name it `time` (in seconds), first"
                )
    if names[0] != "time":
        if "time" in seen:
            raise DataError(
                f"{path}: row 1: first column must be `time`, found `{_shown(names[0])}` "
                f"(`time` is column {names.index('time') + 1})"
            )
        if require_time:
            raise DataError(
                f"{path}: row 1: missing `time` column; found: {_listed(names)}; "
                "for files without one pass `sample_time` in seconds", argument="sample_time"
            )
    return names


def _listed(names: list[str]) -> str:
    """The first :data:`_SHOW_NAMES` names for a message, with the count of the rest."""
    shown = ", ".join(_shown(n) for n in names[:_SHOW_NAMES])
    rest = len(names) - _SHOW_NAMES
    return shown + (f", ... ({rest} more)" if rest > 0 else "")


def _parse_slow(path: Path, names: list[str], lines: list[str], cols: list[int]) -> np.ndarray:
    """Parse the columns ``cols`` cell by cell and raise on the first bad row or cell (the fast
    path failed); every row must have the header's number of fields."""
    ncol = len(names)
    out = np.empty((len(lines), len(cols)))
    for i, line in enumerate(lines):
        row = i + 2
        if line.lstrip().startswith("#"):
            raise DataError(f"{path}: row {row}: {_COMMENT}")
        cells = line.split(",")
        if len(cells) != ncol:
            what = "empty line" if not line.strip() else f"{len(cells)} fields"
            raise DataError(f"{path}: row {row}: {what}, expected {ncol} fields as in the header")
        for jj, j in enumerate(cols):
            cell = cells[j]
            try:
                if "_" in cell:
                    raise ValueError(cell)
                out[i, jj] = float(cell)
            except ValueError:
                if row == 2 and _units_row(cells):
                    raise DataError(
                        f"{path}: row 2: a row of units ({_shown(line.strip())!r}), not numbers; "
                        "write the file without it and the units into manifest.json"
                    ) from None
                raise DataError(
                    f"{path}: column `{_shown(names[j])}` row {row}: not a number "
                    f"({_shown(cell.strip())!r})"
                ) from None
    return out


def _units_row(cells: list[str]) -> bool:
    """Whether a row under the header is text in every cell but its empty ones: a units row
    (``s,mm,bar``), as many exporters write."""
    words = [c.strip() for c in cells if c.strip()]
    if not words:
        return False
    for word in words:
        try:
            float(word)
            return False
        except ValueError:
            continue
    return True


def parse_csv(path: Path, *, require_time: bool = True, keep: Collection[str] | None = None
              ) -> tuple[list[str], np.ndarray]:
    """Read a data CSV file into its column names and a finite float matrix.

    Parameters
    ----------
    path : Path
        The CSV file: a header row of names (first one ``time``), then comma-separated numbers.
    require_time : bool
        Refuse a header without a ``time`` column (else such a file is read as it is; a
        ``time`` column elsewhere than first is always refused).
    keep : collection of str, optional
        Parse only ``time`` and the columns of these names (those the file has); the other
        cells are not read, so a text or empty column a command does not use refuses nothing.
        The header and every row's number of fields are checked whole either way.

    Returns
    -------
    names : list of str
        Column names (the kept ones), ``time`` first if the file has one.
    values : ndarray of shape (n_rows, len(names))
        Every cell as float64; all finite, none larger in magnitude than
        :data:`~.container.MAX_MAGNITUDE`.

    Raises
    ------
    DataError
        One line naming the file and the row and/or column at fault.
    """
    _, kept, values = parse_csv_header(path, require_time=require_time, keep=keep)
    return kept, values


def parse_csv_header(path: Path, *, require_time: bool = True,
                     keep: Collection[str] | None = None
                     ) -> tuple[list[str], list[str], np.ndarray]:
    """:func:`parse_csv`, and the whole header before the names of the kept columns (for a
    message that lists what the file has when it lacks a column)."""
    text = _read_text(path)
    if "\r" in text:  # CRLF (Windows) or CR alone (classic Mac exports) end a line too
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise DataError(f"{path}: empty file, expected a header row starting with `time`")
    if not lines[0].strip():
        raise DataError(f"{path}: row 1: empty header row, expected names starting with `time`")
    if lines[0].lstrip().startswith("#"):
        raise DataError(f"{path}: row 1: {_COMMENT}")
    names = _parse_header(path, lines[0], require_time=require_time)
    body = lines[1:]
    if not body:
        raise DataError(f"{path}: header only, no data rows")
    cols = list(range(len(names))) if keep is None else [
        j for j, n in enumerate(names) if n == "time" or n in keep]
    values: np.ndarray | None = None
    # loadtxt skips blank lines, which shifts row numbers; with `usecols` it takes rows of more
    # fields than the header, which the slow path refuses
    sep = len(names) - 1
    if cols and all(line.strip() for line in body) and (
            keep is None or all(line.count(",") == sep for line in body)):
        try:
            values = np.loadtxt(body, delimiter=",", comments=None, ndmin=2, dtype=float,
                                usecols=None if keep is None else cols)
        except ValueError:
            values = None
        if values is not None and values.shape != (len(body), len(cols)):
            values = None
    if values is None:
        values = _parse_slow(path, names, body, cols)
    bad = unusable_value(values)
    if bad is not None:
        i, jj = divmod(bad[0], values.shape[1])
        j = cols[jj]
        cell = body[i].split(",")[j].strip()
        raise DataError(f"{path}: column `{_shown(names[j])}` row {i + 2}: {bad[1]} "
                        f"({_shown(cell)!r})")
    return names, [names[j] for j in cols], values


def format_csv(names: list[str], values: np.ndarray, *, time_decimals: int = 6,
               exact: bool = False) -> str:
    """Format a header and a float matrix as deterministic CSV text.

    Parameters
    ----------
    names : list of str
        Column names, ``time`` first.
    values : ndarray of shape (n_rows, len(names))
        Finite values; column 0 is time.
    time_decimals : int
        Digits after the decimal point for the time column (``%.6f`` suits 1 kHz);
        the other columns use ``%.9g``.
    exact : bool
        Write the other columns as the shortest text that reads back to the same double
        (Python's ``repr``) instead of ``%.9g``.

    Returns
    -------
    str
        The file content, ``\\n`` line endings, trailing newline.
    """
    n_rows, n_cols = values.shape
    row = f"%.{time_decimals}f" + (",%r" if exact else ",%.9g") * (n_cols - 1) + "\n"
    parts = [",".join(names) + "\n"]
    for start in range(0, n_rows, _CHUNK):
        block = values[start : start + _CHUNK]
        parts.append((row * block.shape[0]) % tuple(block.ravel().tolist()))
    return "".join(parts)


def check_time_column(
    where: object, time: np.ndarray, *, uniform: bool, tolerance: float = 0.01
) -> None:
    """Validate a time column read from a file (index ``i`` is file row ``i + 2``).

    Parameters
    ----------
    where : object
        File named in messages.
    time : ndarray of shape (n_rows,)
        Time stamps in seconds.
    uniform : bool
        Also require every step within ``tolerance`` (relative) of the median step, give or
        take what the stamps' representation as doubles allows (:func:`.step_slack`).
    tolerance : float
        Allowed relative jitter.

    Raises
    ------
    DataError
        Fewer than 2 rows, a duplicate or decreasing time stamp, or non-uniform sampling.
    """
    if time.shape[0] < 2:
        raise DataError(f"{where}: only {time.shape[0]} data row; at least 2 samples are needed")
    steps = np.diff(time)
    bad = np.flatnonzero(~(steps > 0))
    if bad.size:
        k = int(bad[0])
        if steps[k] == 0:
            raise DataError(
                f"{where}: column `time` row {k + 3}: duplicate time stamp {float(time[k + 1])!r} "
                f"(same as row {k + 2})"
            )
        raise DataError(
            f"{where}: column `time` row {k + 3}: time not strictly increasing "
            f"({float(time[k + 1])!r} after {float(time[k])!r})"
        )
    if not uniform:
        return
    median = float(np.median(steps))
    jitter = np.abs(steps - median) / median
    # epoch stamps (1.7e9 s) in doubles: uniform 50 kHz stamps have steps 1 % apart
    bad = np.flatnonzero(np.abs(steps - median) > tolerance * median + step_slack(time))
    if bad.size:
        k = int(bad[0])
        raise DataError(
            f"{where}: column `time` row {k + 3}: non-uniform sampling (step {steps[k]:.6g} s, "
            f"median {median:.6g} s, {100 * jitter[k]:.3g} % off > {100 * tolerance:g} %); "
            "resample onto a uniform grid with `resample` (a rate in Hz)", argument="resample"
        )
