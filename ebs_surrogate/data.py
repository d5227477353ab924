"""Datasets: named signals with units on a uniform time base, read, validated and written.

CSV parsing/formatting lives in :mod:`ebs_surrogate.io_csv`, MDF access in
:mod:`ebs_surrogate.io_mdf`; this module turns their raw arrays into validated datasets.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import io_csv, io_mdf
from .errors import DataError
from .fileio import atomic_write_bytes, atomic_write_text, ensure_writable_dir
from .signals import SIGNAL_NAMES, SIGNALS, unit_of

__all__ = [
    "Dataset",
    "read_csv",
    "read_mdf",
    "read_dataset",
    "write_csv",
    "write_mdf",
    "write_manifest",
    "resample",
    "split",
    "require_signals",
    "uniform_grid",
    "rounded_step",
    "MANIFEST_NAME",
    "JITTER_TOLERANCE",
]

PathLike = str | os.PathLike[str]

#: File name of the manifest looked up next to a CSV file.
MANIFEST_NAME = "manifest.json"
#: Largest allowed deviation of a time step from the median step, relative to the median.
JITTER_TOLERANCE = 0.01


@dataclass(frozen=True)
class Dataset:
    """Named signals sampled on one strictly increasing time base.

    Parameters
    ----------
    time : ndarray of shape (n_samples,)
        Sample time stamps in seconds, strictly increasing.
    signals : mapping of str to ndarray of shape (n_samples,)
        Signal values by name, in column order.
    units : mapping of str to str
        Unit of each signal (missing entries mean ``""``).
    name : str
        Short name used in messages and reports (e.g. the file stem).
    nominal_sample_time : float, optional
        The sample time the data were taken with (a manifest's ``sample_time``,
        ``--sample-time``, or ``1 / rate`` after resampling); see :attr:`sample_time`.
    """

    time: np.ndarray
    signals: Mapping[str, np.ndarray]
    units: Mapping[str, str] = field(default_factory=dict)
    name: str = ""
    nominal_sample_time: float | None = None

    def __post_init__(self) -> None:
        time = np.ascontiguousarray(self.time, dtype=float)
        if time.ndim != 1:
            raise DataError(
                f"{self._where()}: `time` has shape {time.shape}, expected (n_samples,)"
            )
        sig: dict[str, np.ndarray] = {}
        for key, values in self.signals.items():
            arr = np.ascontiguousarray(values, dtype=float)
            if arr.shape != time.shape:
                raise DataError(
                    f"{self._where()}: column `{key}` has shape {arr.shape}, expected {time.shape}"
                )
            sig[key] = arr
        object.__setattr__(self, "time", time)
        object.__setattr__(self, "signals", sig)
        object.__setattr__(self, "units", {k: str(self.units.get(k, "")) for k in sig})

    def _where(self) -> str:
        return self.name or "dataset"

    @property
    def columns(self) -> tuple[str, ...]:
        """Signal names in column order (``time`` excluded)."""
        return tuple(self.signals)

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.time.shape[0])

    @property
    def duration(self) -> float:
        """Time span from the first to the last sample, in seconds."""
        return float(self.time[-1] - self.time[0]) if self.n_samples else 0.0

    @property
    def sample_time(self) -> float:
        """Sample interval in seconds.

        One rule: :attr:`nominal_sample_time` when known; otherwise the median time step
        rounded to the resolution of the time stamps (:func:`rounded_step`), so a 6-decimal
        time column of 1 kHz data gives exactly ``0.001``, not ``0.0009999999999994458``.
        """
        if self.nominal_sample_time is not None:
            return float(self.nominal_sample_time)
        if self.n_samples < 2:
            raise DataError(f"{self._where()}: fewer than 2 samples, no sample time")
        return rounded_step(self.time)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise DataError(
                f"{self._where()}: unknown signal `{name}`; found: {', '.join(self.columns)}"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self.signals

    def select(self, names: Iterable[str]) -> Dataset:
        """Return a dataset with only the named signals, in the given order."""
        names = list(names)
        return Dataset(self.time, {n: self[n] for n in names}, self.units, self.name,
                       self.nominal_sample_time)

    def matrix(self, names: Iterable[str]) -> np.ndarray:
        """Stack the named signals as columns of an array of shape (n_samples, len(names))."""
        return np.column_stack([self[n] for n in names])

    def slice(self, start: int, stop: int | None = None) -> Dataset:
        """Return samples ``start:stop`` as a new dataset."""
        sl = np.s_[start:stop]
        return Dataset(
            self.time[sl], {k: v[sl] for k, v in self.signals.items()}, self.units, self.name,
            self.nominal_sample_time,
        )

    def resample(self, rate: float) -> Dataset:
        """Return the signals linearly interpolated onto a uniform grid of ``rate`` Hz.

        See :func:`resample`.
        """
        return resample(self, rate)


# --------------------------------------------------------------------------- helpers


def _check_rate(rate: object, option: str) -> float:
    if isinstance(rate, bool) or not isinstance(rate, int | float | np.floating | np.integer):
        raise DataError(f"`{option}` must be a positive number of Hz, got {rate!r}")
    value = float(rate)
    if not (math.isfinite(value) and value > 0):
        raise DataError(f"`{option}` must be a positive number of Hz, got {rate!r}")
    return value


def rounded_step(time: np.ndarray) -> float:
    """Median step of a time column, rounded to the resolution of its time stamps.

    The resolution is the coarsest decimal grid ``10**-d`` (``d <= 12``) that holds every time
    stamp to rounding; the median step is rounded to ``d`` decimals.  Time stamps on no such
    grid (e.g. jittered logs) give the median rounded to 12 significant digits.

    Parameters
    ----------
    time : ndarray of shape (n,), n >= 2

    Returns
    -------
    float
    """
    median = float(np.median(np.diff(time)))
    scale = float(np.max(np.abs(time))) or 1.0
    for d in range(13):
        grid = time * 10.0**d
        slack = 8 * np.finfo(float).eps * scale * 10.0**d + 1e-9
        if float(np.max(np.abs(grid - np.rint(grid)))) <= slack:
            step = round(median, d)
            if step > 0:
                return step
    return float(f"{median:.12g}")


def uniform_grid(start: float, stop: float, rate: float) -> np.ndarray:
    """Return ``start + k / rate`` for every ``k >= 0`` with the time not after ``stop``.

    Parameters
    ----------
    start, stop : float
        First and last admissible time, in seconds.
    rate : float
        Sample rate in Hz.

    Returns
    -------
    ndarray of shape (n,)
        The grid in seconds (a point within 1e-6 samples of ``stop`` counts as inside).
    """
    n = int(math.floor((stop - start) * rate + 1e-6)) + 1
    return start + np.arange(max(n, 0)) / rate


def _interpolate(dataset: Dataset, rate: float) -> Dataset:
    time = dataset.time
    if dataset.n_samples < 2:
        raise DataError(f"{dataset._where()}: fewer than 2 samples, cannot resample")
    bad = np.flatnonzero(~(np.diff(time) > 0))
    if bad.size:
        raise DataError(
            f"{dataset._where()}: time not strictly increasing at sample {int(bad[0]) + 1}; "
            "cannot resample"
        )
    grid = uniform_grid(float(time[0]), float(time[-1]), rate)
    if grid.shape[0] < 2:
        raise DataError(
            f"{dataset._where()}: {dataset.duration:.6g} s at {rate:g} Hz gives fewer than "
            "2 samples"
        )
    signals = {k: np.interp(grid, time, v) for k, v in dataset.signals.items()}
    return Dataset(grid, signals, dataset.units, dataset.name, 1.0 / rate)


def _check_writable(dataset: Dataset, path: Path) -> None:
    if dataset.n_samples == 0:
        raise DataError(f"{path}: {dataset._where()} has no samples, nothing to write")
    if "time" in dataset.signals:
        raise DataError(f"{path}: signal name `time` is reserved for the time column")
    for j, (name, values) in enumerate([("time", dataset.time), *dataset.signals.items()]):
        if not name or name != name.strip() or any(c in name for c in ',"\n\r'):
            raise DataError(f"{path}: column {j + 1} has an invalid name {name!r}")
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise DataError(
                f"{path}: column `{name}` sample {int(bad[0])}: not finite "
                f"({values[bad[0]]}); refusing to write"
            )


def _time_decimals(dataset: Dataset) -> int:
    if dataset.n_samples < 2:
        return 6
    step = float(np.median(np.diff(dataset.time)))
    if not step > 0:
        return 6
    return max(6, min(15, math.ceil(-math.log10(step) - 1e-3) + 3))


def _clean(x: float) -> float:
    """Round to 12 significant digits so that manifests do not show float noise."""
    return float(f"{x:.12g}")


# --------------------------------------------------------------------------- public API


def resample(dataset: Dataset, rate: float) -> Dataset:
    """Linearly interpolate every signal onto a uniform grid of ``rate`` Hz.

    The grid starts at the first time stamp and ends at or before the last one. No
    anti-alias filter is applied: low-pass the signals first when down-sampling a lot.

    Parameters
    ----------
    dataset : Dataset
        Data with a strictly increasing (possibly non-uniform) time base.
    rate : float
        Target sample rate in Hz.

    Returns
    -------
    Dataset
        Same signals, units and name on the new time base.
    """
    return _interpolate(dataset, _check_rate(rate, "rate"))


def split(dataset: Dataset, fraction: float) -> tuple[Dataset, Dataset]:
    """Split a dataset in time: the first ``fraction`` of the samples, then the rest.

    Parameters
    ----------
    dataset : Dataset
        Data to split.
    fraction : float
        Share of the samples in the first part, ``0 < fraction < 1``.

    Returns
    -------
    (Dataset, Dataset)
        ``round(n * fraction)`` samples, then the remaining ones (time stamps unchanged).
        Each part has at least 2 samples.
    """
    if isinstance(fraction, bool) or not isinstance(fraction, int | float | np.floating):
        raise DataError(f"`fraction` must be a number between 0 and 1, got {fraction!r}")
    if not 0 < fraction < 1:
        raise DataError(f"`fraction` must be between 0 and 1 (exclusive), got {fraction!r}")
    n = dataset.n_samples
    k = int(round(n * float(fraction)))
    if k < 2 or n - k < 2:
        raise DataError(
            f"`fraction` {fraction!r} splits {dataset._where()} ({n} samples) into {k} and "
            f"{n - k} samples; each part needs at least 2"
        )
    return dataset.slice(0, k), dataset.slice(k)


def require_signals(dataset: Dataset, names: Iterable[str], *, option: str) -> None:
    """Raise unless every name is a signal of ``dataset``.

    Parameters
    ----------
    dataset : Dataset
        Data to check.
    names : iterable of str (or a single str)
        Required signal names.
    option : str
        Option or argument the names came from, used as the message prefix (``"--inputs"``).

    Raises
    ------
    DataError
        ``"{option}: unknown signal `x`; {dataset.name} has: a, b, c"``.
    """
    wanted = [names] if isinstance(names, str) else list(names)
    missing = [n for n in wanted if n not in dataset.signals]
    if missing:
        label = "signal" if len(missing) == 1 else "signals"
        listed = ", ".join(f"`{m}`" for m in missing)
        raise DataError(
            f"{option}: unknown {label} {listed}; {dataset._where()} has: "
            f"{', '.join(dataset.columns)}"
        )


def read_csv(
    path: PathLike,
    *,
    manifest: PathLike | None = None,
    resample: float | None = None,
    sample_time: float | None = None,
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
        get their unit from :data:`ebs_surrogate.signals.SIGNALS`, else ``""``.
    resample : float, optional
        Resample onto a uniform grid of this rate in Hz (then non-uniform input is accepted).
    sample_time : float, optional
        Sample time in seconds (``--sample-time``).  A file without a ``time`` column gets the
        time stamps ``k * sample_time``; with one, the column must agree with it.

    Returns
    -------
    Dataset
        Named ``path.name``; its :attr:`Dataset.sample_time` is ``sample_time``, else the
        manifest's ``sample_time``, else the median step rounded to the time resolution.

    Raises
    ------
    DataError
        One line naming the file and the row/column: missing or empty file, header only,
        bad header (``time`` not first, missing without ``sample_time``, duplicate or empty
        name), ragged row, non-numeric or non-finite cell, time not strictly increasing or
        duplicated, non-uniform sampling, sample time disagreeing with the manifest or
        ``sample_time``, bad manifest.
    """
    rate = None if resample is None else _check_rate(resample, "resample")
    if sample_time is not None:
        sample_time = _check_sample_time(sample_time)
    path = Path(path)
    names, values = io_csv.parse_csv(path, require_time=sample_time is None)
    has_time = names[0] == "time"
    if has_time:
        time = values[:, 0]
        io_csv.check_time_column(path, time, uniform=rate is None, tolerance=JITTER_TOLERANCE)
    else:
        if values.shape[0] < 2:
            raise DataError(f"{path}: only {values.shape[0]} data row; at least 2 samples "
                            "are needed")
        time = np.arange(values.shape[0]) * float(sample_time)  # type: ignore[arg-type]
    mpath = Path(manifest) if manifest is not None else path.parent / MANIFEST_NAME
    manifest_units, manifest_ts = io_csv.read_manifest(mpath, required=manifest is not None)
    if has_time and rate is None:
        step = float(np.median(np.diff(time)))
        for given, source in ((manifest_ts, f"`sample_time` in {mpath}"),
                              (sample_time, "--sample-time")):
            if given is not None and abs(step - given) > JITTER_TOLERANCE * given:
                raise DataError(
                    f"{path}: column `time`: sample time {step:.6g} s differs from "
                    f"{source} ({given:.6g} s)"
                )
    elif not has_time and manifest_ts is not None:
        if abs(float(sample_time) - manifest_ts) > JITTER_TOLERANCE * manifest_ts:  # type: ignore[arg-type]
            raise DataError(f"{path}: --sample-time {sample_time:g} s differs from "
                            f"`sample_time` {manifest_ts:g} s in {mpath}")
    first = 1 if has_time else 0
    units = {n: manifest_units.get(n, unit_of(n)) for n in names[first:]}
    signals = {n: values[:, j] for j, n in enumerate(names) if j >= first}
    nominal = sample_time if sample_time is not None else manifest_ts
    dataset = Dataset(time, signals, units, path.name, nominal)
    return dataset if rate is None else _interpolate(dataset, rate)


def _check_sample_time(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise DataError(f"--sample-time must be a positive number of seconds, got {value!r}")
    ts = float(value)
    if not (math.isfinite(ts) and ts > 0):
        raise DataError(f"--sample-time must be a positive number of seconds, got {value!r}")
    return ts


def read_mdf(path: PathLike, channels: Sequence[str], *, rate: float) -> Dataset:
    """Read channels of an MDF file and resample them onto one uniform time base.

    Parameters
    ----------
    path : path-like
        MDF 4 (``.mf4``) or MDF 3 file; needs the optional dependency asammdf.
    channels : sequence of str
        Channel names to read (first occurrence if a name is in several groups).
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
    fs = _check_rate(rate, "rate")
    path = Path(path)
    names = [channels] if isinstance(channels, str) else list(channels)
    if not names:
        raise DataError(f"{path}: `channels` is empty; name at least one channel")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise DataError(f"{path}: `channels` lists `{dupes[0]}` more than once")
    raw = io_mdf.load_channels(path, names)
    start = max(float(ts[0]) for ts, _, _ in raw.values())
    stop = min(float(ts[-1]) for ts, _, _ in raw.values())
    grid = uniform_grid(start, stop, fs)
    if grid.shape[0] < 2:
        raise DataError(
            f"{path}: channels {', '.join(names)} share {max(stop - start, 0.0):.6g} s of data, "
            f"fewer than 2 samples at {fs:g} Hz"
        )
    signals = {n: np.interp(grid, ts, vals) for n, (ts, vals, _) in raw.items()}
    units = {n: unit or unit_of(n) for n, (_, _, unit) in raw.items()}
    return Dataset(grid, signals, units, path.name, 1.0 / fs)


def read_dataset(
    path: PathLike,
    *,
    channels: Sequence[str] | None = None,
    rate: float | None = None,
    sample_time: float | None = None,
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

    Returns
    -------
    Dataset
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        dataset = read_csv(path, resample=rate, sample_time=sample_time)
        if channels is None:
            return dataset
        require_signals(dataset, channels, option="channels")
        return dataset.select(channels)
    if suffix in (".mf4", ".mdf"):
        if rate is None:
            raise DataError(f"{path}: MDF data needs a sample rate; pass `rate` in Hz")
        if channels is None:
            available = io_mdf.list_channels(path)
            channels = [n for n in SIGNAL_NAMES if n in available]
            if not channels:
                raise DataError(
                    f"{path}: no channel named like a known signal; pass `channels`; "
                    f"available: {', '.join(available[:8])}"
                )
        return read_mdf(path, channels, rate=rate)
    raise DataError(f"{path}: unsupported file type `{path.suffix}`; expected .csv, .mf4 or .mdf")


def write_csv(dataset: Dataset, path: PathLike, *, option: str = "--out") -> Path:
    """Write a dataset as CSV, atomically and deterministically.

    ``time`` is written with ``%.6f`` (more decimals for sample times below 0.1 ms), the
    signals with ``%.9g``. The parent directory is created if needed.

    Parameters
    ----------
    dataset : Dataset
        Finite data with at least one sample.
    path : path-like
        Target file.
    option : str
        Option named in the message when the directory is not writable.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    ensure_writable_dir(path.parent, option=option)
    _check_writable(dataset, path)
    names = ["time", *dataset.columns]
    values = np.column_stack([dataset.time, *dataset.signals.values()])
    text = io_csv.format_csv(names, values, time_decimals=_time_decimals(dataset))
    atomic_write_text(path, text)
    return path


def write_mdf(dataset: Dataset, path: PathLike, *, option: str = "--out") -> Path:
    """Write a dataset as an MDF 4.10 file (one group, float64 channels with units), atomically.

    Parameters
    ----------
    dataset : Dataset
        Finite data with at least one sample.
    path : path-like
        Target file, conventionally ``.mf4``.
    option : str
        Option named in the message when the directory is not writable.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    ensure_writable_dir(path.parent, option=option)
    _check_writable(dataset, path)
    atomic_write_bytes(path, io_mdf.mdf_bytes(path, dataset.time, dataset.signals, dataset.units))
    return path


def write_manifest(
    directory: PathLike,
    datasets: Mapping[str, Dataset] | Dataset,
    *,
    extra: dict[str, Any] | None = None,
    option: str = "--out",
) -> Path:
    """Write ``manifest.json`` describing data files in ``directory``, atomically.

    Parameters
    ----------
    directory : path-like
        Directory of the data files (created if needed).
    datasets : mapping of file name to Dataset, or one Dataset
        The files described; a single dataset is listed under its name (``.csv`` appended
        when it has no suffix). All must share one sample time.
    extra : dict, optional
        More top-level JSON entries (e.g. ``{"seed": 0}``); may not replace
        ``sample_time``, ``signals`` or ``files``.
    option : str
        Option named in the message when the directory is not writable.

    Returns
    -------
    Path
        The manifest path. Content: ``sample_time`` (s), ``signals`` (name -> ``unit`` and,
        for known signals, ``description``), ``files`` (name -> ``columns``, ``duration``,
        ``n_samples``), plus ``extra``; keys sorted, 2-space indent.
    """
    directory = ensure_writable_dir(directory, option=option)
    if isinstance(datasets, Dataset):
        stem = datasets.name or "data"
        datasets = {stem if Path(stem).suffix else f"{stem}.csv": datasets}
    if not datasets:
        raise DataError(f"{option} {directory}: no datasets to describe in {MANIFEST_NAME}")
    steps = {fname: ds.sample_time for fname, ds in datasets.items()}
    first_name, first = next(iter(steps.items()))
    for fname, step in steps.items():
        if abs(step - first) > 1e-6 * first:
            raise DataError(
                f"{option} {directory}: {fname} has sample time {step:.6g} s but "
                f"{first_name} has {first:.6g} s; one manifest needs one sample time"
            )
    signals: dict[str, dict[str, str]] = {}
    for fname, ds in datasets.items():
        for name in ds.columns:
            unit = ds.units.get(name, "")
            if name in signals and signals[name]["unit"] != unit:
                raise DataError(
                    f"{option} {directory}: {fname}: signal `{name}` has unit {unit!r}, "
                    f"another file has {signals[name]['unit']!r}"
                )
            entry = {"unit": unit}
            if name in SIGNALS:
                entry["description"] = SIGNALS[name].description
            signals[name] = entry
    doc: dict[str, Any] = {
        "sample_time": _clean(first),
        "signals": signals,
        "files": {
            fname: {
                "columns": ["time", *ds.columns],
                "duration": _clean(ds.duration),
                "n_samples": ds.n_samples,
            }
            for fname, ds in datasets.items()
        },
    }
    for key, value in (extra or {}).items():
        if key in doc:
            raise DataError(f"extra: key `{key}` is reserved in {MANIFEST_NAME}")
        doc[key] = value
    try:
        text = json.dumps(doc, sort_keys=True, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise DataError(f"extra: not JSON-serialisable ({exc})") from None
    target = directory / MANIFEST_NAME
    atomic_write_text(target, text)
    return target
