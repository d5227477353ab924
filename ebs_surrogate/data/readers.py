"""Read data files (CSV with its manifest, MDF) into validated :class:`~.container.Dataset` objects.

CSV parsing is in :mod:`.io_csv`, MDF access in :mod:`.io_mdf`; this module turns their raw
arrays into datasets.
"""

from __future__ import annotations

import math
import os
from collections.abc import Collection, Sequence
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..fileio import read_json
from ..signals import SIGNAL_NAMES, unit_of
from . import io_csv, io_mdf
from .container import JITTER_TOLERANCE, Dataset, require_signals
from .container import resample as resample_dataset
from .house_units import to_house_units
from .resampling import bridged_gaps, check_rate, step_slack, time_unit_hint, uniform_grid

__all__ = ["read_csv", "read_mdf", "read_dataset", "read_manifest", "time_in_seconds",
           "MANIFEST_NAME", "MDF_SUFFIXES", "TIME_UNITS"]

PathLike = str | os.PathLike[str]

#: File name of the manifest looked up next to a CSV file.
MANIFEST_NAME = "manifest.json"

#: Suffixes (lower case) of the files :func:`read_dataset` reads as MDF.
MDF_SUFFIXES = (".mf4", ".mdf")


def read_csv(
    path: PathLike,
    *,
    manifest: PathLike | None = None,
    resample: float | None = None,
    sample_time: float | None = None,
    keep: Collection[str] | None = None,
) -> Dataset:
    """Read and validate a data CSV file.

    Parameters
    ----------
    path : path-like
        CSV file: header row of signal names, first column ``time`` in seconds (optional when
        ``sample_time`` is given).
    manifest : path-like, optional
        Manifest giving units (``{"sample_time": ..., "signals": {name: {"unit": ...}}}``).
        Default: ``manifest.json`` next to ``path`` if it exists. Signals it does not list
        get their unit from :data:`ebs_surrogate.signals.SIGNALS`, else ``""``.  A unit it
        gives ``time`` (``ms``, ``us``, ``ns``; :data:`TIME_UNITS`) is converted to seconds
        exactly before any check of the time column.
    resample : float, optional
        Resample onto a uniform grid of this rate in Hz (then non-uniform input is accepted).
    sample_time : float, optional
        Sample time in seconds.  A file without a ``time`` column gets the
        time stamps ``k * sample_time``; with one, the column must agree with it.
    keep : collection of str, optional
        Read only these signals (of those the file has) besides ``time``; the other columns
        are not parsed, so a text or empty column nobody uses refuses nothing
        (:func:`~.io_csv.parse_csv`).

    Returns
    -------
    Dataset
        Named ``path.name``; its :attr:`Dataset.sample_time` is ``1 / resample`` when
        resampled, else ``sample_time``, else the manifest's ``sample_time``, else the median
        step rounded to the time resolution.

    Raises
    ------
    DataError
        One line naming the file and the row/column: missing or empty file, header only,
        bad header (``time`` not first, missing without ``sample_time``, spelt otherwise
        such as ``Time`` or ``time [s]``, duplicate, empty or quoted name), ragged row,
        non-numeric or non-finite cell, time not strictly increasing or duplicated,
        non-uniform sampling, sample time disagreeing with the manifest or ``sample_time``,
        bad manifest.
    """
    rate = None if resample is None else check_rate(resample, "resample")
    if sample_time is not None:
        sample_time = _check_sample_time(sample_time)
    path = Path(path)
    header, names, values = io_csv.parse_csv_header(path, require_time=sample_time is None,
                                                    keep=keep)
    has_time = names[0] == "time"
    mpath = Path(manifest) if manifest is not None else path.parent / MANIFEST_NAME
    manifest_units, manifest_ts = read_manifest(mpath, required=manifest is not None)
    if has_time:
        time = time_in_seconds(values[:, 0], manifest_units.get("time", ""), path, mpath)
        io_csv.check_time_column(path, time, uniform=rate is None, tolerance=JITTER_TOLERANCE)
    else:
        if values.shape[0] < 2:
            raise DataError(f"{path}: only {values.shape[0]} data row; at least 2 samples "
                            "are needed")
        time = np.arange(values.shape[0]) * float(sample_time)  # type: ignore[arg-type]
    if has_time:  # resampled or not, the column must be what the manifest and caller say
        step = float(np.median(np.diff(time)))
        for given, source, argument in ((manifest_ts, f"`sample_time` in {mpath}", None),
                                        (sample_time, "`sample_time`", "sample_time")):
            if given is not None and abs(step - given) > (JITTER_TOLERANCE * given
                                                          + step_slack(time)):
                raise DataError(
                    f"{path}: column `time`: sample time {step:.6g} s differs from "
                    f"{source} ({given:.6g} s){time_unit_hint(step, given)}", argument=argument
                )
    elif not has_time and manifest_ts is not None:
        if abs(float(sample_time) - manifest_ts) > JITTER_TOLERANCE * manifest_ts:  # type: ignore[arg-type]
            raise DataError(f"{path}: `sample_time` {sample_time:g} s differs from the "
                            f"manifest's sample time {manifest_ts:g} s ({mpath})",
                            argument="sample_time")
    first = 1 if has_time else 0
    units = {n: manifest_units.get(n, unit_of(n)) for n in names[first:]}
    signals = {n: values[:, j] for j, n in enumerate(names) if j >= first}
    nominal = sample_time if sample_time is not None else manifest_ts
    unread = len(header) > len(names)  # keep= left columns unparsed: messages list them too
    listed = tuple(n for n in header if n != "time") if unread else ()
    dataset = to_house_units(Dataset(time, signals, units, name=path.name,
                                     nominal_sample_time=nominal, header=listed), str(path))
    return dataset if rate is None else resample_dataset(dataset, rate)


#: Units a manifest may declare for the ``time`` column: the power of ten below the second.
TIME_UNITS = {"s": 0, "ms": 3, "us": 6, "\u00b5s": 6, "\u03bcs": 6, "ns": 9}


def time_in_seconds(time: np.ndarray, unit: str, path: Path, mpath: Path) -> np.ndarray:
    """The ``time`` column in seconds: divided exactly by ``10**k`` for the unit the manifest
    declares (``ms``, ``us``, ``ns``; none or ``s`` as it is).

    Raises
    ------
    DataError
        Naming the manifest, for a unit of ``time`` that is not one of :data:`TIME_UNITS`.
    """
    k = TIME_UNITS.get(unit.strip(), None if unit.strip() else 0)
    if k is None:
        raise DataError(
            f"{path}: column `time` has unit `{unit}` in {mpath}, which cannot be converted "
            f"exactly to `s` (known: {', '.join(TIME_UNITS)})")
    return time if k == 0 else time / 10.0**k


def _check_sample_time(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise DataError(f"`sample_time` must be a positive number of seconds, got {value!r}",
                        argument="sample_time")
    ts = float(value)
    if not (math.isfinite(ts) and ts > 0):
        raise DataError(f"`sample_time` must be a positive number of seconds, got {value!r}",
                        argument="sample_time")
    return ts


def read_mdf(path: PathLike, channels: Sequence[str], *, rate: float) -> Dataset:
    """Read channels of an MDF file and resample them onto one uniform time base.

    Parameters
    ----------
    path : path-like
        MDF 4 (``.mf4``) or MDF 3 file; needs the optional dependency asammdf.
    channels : sequence of str
        Channel names to read; a name in several groups is read from the group with the
        most samples (the first of those on a tie).
    rate : float
        Sample rate of the result in Hz. The grid starts at the first time common to all
        channels and ends at or before the last common time; values are linearly
        interpolated (no anti-alias filter).

    Returns
    -------
    Dataset
        Named ``path.name``; units from the file, else from the signal table.

    Raises
    ------
    DataError
        asammdf missing, file missing/empty/corrupt, channel missing (a few available
        names are listed), non-numeric or non-finite channel, channels not overlapping.
    """
    fs = check_rate(rate, "rate")
    path = Path(path)
    names = [channels] if isinstance(channels, str) else list(channels)
    if not names:
        raise DataError(f"{path}: `channels` is empty; name at least one channel",
                        argument="channels")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise DataError(f"{path}: `channels` lists `{dupes[0]}` more than once",
                        argument="channels")
    raw = io_mdf.load_channels(path, names)
    start = max(float(ts[0]) for ts, _, _ in raw.values())
    stop = min(float(ts[-1]) for ts, _, _ in raw.values())
    grid = uniform_grid(start, stop, fs, where=str(path))
    if grid.shape[0] < 2:
        raise DataError(
            f"{path}: channels {', '.join(names)} share {max(stop - start, 0.0):.6g} s of data, "
            f"fewer than 2 samples at {fs:g} Hz"
        )
    signals = {n: np.interp(grid, ts, vals) for n, (ts, vals, _) in raw.items()}
    units = {n: unit or unit_of(n) for n, (_, _, unit) in raw.items()}
    # one note per distinct gap text: channels of one group share their time stamps
    gaps: dict[str, list[str]] = {}
    for n, (ts, _, _) in raw.items():
        text = bridged_gaps(ts, fs)
        if text is not None:
            gaps.setdefault(text, []).append(f"`{n}`")
    notes = tuple(f"{path}: channel{'s' if len(ns) > 1 else ''} {', '.join(ns)}: {text}"
                  for text, ns in gaps.items())
    return to_house_units(Dataset(grid, signals, units, name=path.name,
                                  nominal_sample_time=1.0 / fs, notes=notes), str(path))


def read_dataset(
    path: PathLike,
    *,
    channels: Sequence[str] | None = None,
    rate: float | None = None,
    sample_time: float | None = None,
    keep: Collection[str] | None = None,
) -> Dataset:
    """Read a CSV or MDF file, chosen by suffix.

    Parameters
    ----------
    path : path-like
        ``.csv``, or ``.mf4`` / ``.mdf``.
    channels : sequence of str, optional
        Signals to keep (CSV) or read (MDF). Default: every CSV column; for MDF every
        channel named in the signal table.
    rate : float, optional
        Resample to this rate in Hz. Required for MDF.
    sample_time : float, optional
        CSV only: sample time in seconds, required for a file without a ``time`` column
        (see :func:`read_csv`).
    keep : collection of str, optional
        CSV only, without ``channels``: parse only these of the columns the file has (a
        missing one is the caller's to name; see :func:`read_csv`).

    Returns
    -------
    Dataset
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        dataset = read_csv(path, resample=rate, sample_time=sample_time,
                           keep=channels if channels is not None else keep)
        if channels is None:
            return dataset
        require_signals(dataset, channels, argument="channels")
        return dataset.select(channels)
    if suffix in MDF_SUFFIXES:
        if rate is None:
            raise DataError(f"{path}: MDF data needs a sample rate; pass `rate` in Hz",
                            argument="rate")
        if channels is None:
            available = io_mdf.list_channels(path)
            channels = [n for n in SIGNAL_NAMES if n in available]
            if not channels:
                raise DataError(
                    f"{path}: no channel named like a known signal; pass `channels`; "
                    f"available: {', '.join(available[:8])}", argument="channels"
                )
        return read_mdf(path, channels, rate=rate)
    raise DataError(f"{path}: unsupported file type `{path.suffix}`; expected .csv, .mf4 or .mdf")


#: Top-level manifest keys by their spelling without case, ``_``, ``-`` and spaces: a key
#: spelt so but otherwise (``Signals``, ``sampletime``, ``units``) is refused, not ignored.
_MANIFEST_SPELLINGS = {"sampletime": "sample_time", "signals": "signals", "signal": "signals",
                       "units": "signals", "unit": "signals", "files": "files"}


def read_manifest(mpath: Path, *, required: bool) -> tuple[dict[str, str], float | None]:
    """Return (units by signal, ``sample_time`` or None) from a data manifest.

    A missing file gives ``({}, None)`` unless ``required``.  Keys other than those the
    writer writes are kept unread, but a misspelling of ``sample_time`` or ``signals``
    (``Signals``, ``sampletime``, ``units``) and a signal entry's key other than ``unit`` and
    ``description`` are refused: ignored, they would leave the data in the wrong units.
    """
    if mpath.is_dir():  # not a manifest that is absent: one that cannot be read
        raise DataError(f"{mpath}: is a folder, expected a manifest file (JSON)")
    if not mpath.is_file():
        if required:
            raise DataError(f"{mpath}: no such manifest file")
        return {}, None
    doc = read_json(mpath, str(mpath), DataError)
    if not isinstance(doc, dict):
        raise DataError(f"{mpath}: manifest must be a JSON object")
    for key in doc:  # other keys are the writer's extras (generator, seed): kept, unread
        meant = _MANIFEST_SPELLINGS.get(key.lower().replace("_", "").replace("-", "")
                                        .replace(" ", ""))
        if meant is not None and key != meant:
            raise DataError(f"{mpath}: unknown key `{key}`; the manifest's key is `{meant}` "
                            "(a misspelt key would be ignored)")
    entries = doc.get("signals", {})
    if not isinstance(entries, dict):
        raise DataError(f'{mpath}: `signals` must be an object of name -> {{"unit": ...}}')
    units: dict[str, str] = {}
    for name, entry in entries.items():
        unknown = sorted(set(entry) - {"unit", "description"}) if isinstance(entry, dict) else []
        if unknown:
            raise DataError(f"{mpath}: unknown key `signals.{name}.{unknown[0]}` (a signal has "
                            "`unit` and `description`)")
        unit = entry.get("unit", None) if isinstance(entry, dict) else entry
        if not isinstance(unit, str):
            raise DataError(f"{mpath}: `signals.{name}.unit` must be a string, got {unit!r}")
        units[name] = unit
    sample_time = doc.get("sample_time")
    if sample_time is not None:
        if isinstance(sample_time, bool) or not isinstance(sample_time, int | float):
            raise DataError(f"{mpath}: `sample_time` must be a number, got {sample_time!r}")
        if not (math.isfinite(sample_time) and sample_time > 0):
            raise DataError(f"{mpath}: `sample_time` must be positive, got {sample_time!r}")
        sample_time = float(sample_time)
    return units, sample_time
