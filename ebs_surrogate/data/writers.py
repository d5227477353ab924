"""Write datasets as CSV or MDF files and describe them in a manifest, atomically.

Every writer checks the data first and writes through :mod:`ebs_surrogate.fileio`, so a failed
write leaves no partial file.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from ..fileio import (
    atomic_write_bytes,
    atomic_write_text,
    atomic_write_texts,
    ensure_writable_dir,
)
from ..signals import SIGNALS
from . import io_csv, io_mdf
from .container import Dataset, unusable_value
from .readers import MANIFEST_NAME

__all__ = ["write_csv", "write_mdf", "write_manifest", "write_csv_set"]

PathLike = str | os.PathLike[str]


def _check_writable(dataset: Dataset, path: Path) -> None:
    if dataset.n_samples == 0:
        raise DataError(f"{path}: {dataset._where()} has no samples, nothing to write")
    if "time" in dataset.signals:
        raise DataError(f"{path}: signal name `time` is reserved for the time column")
    for j, (name, values) in enumerate([("time", dataset.time), *dataset.signals.items()]):
        if not name or name != name.strip() or any(c in name for c in ',"\n\r'):
            raise DataError(f"{path}: column {j + 1} has an invalid name {name!r}")
        unusable = unusable_value(values)
        if unusable is not None:
            k, why = unusable
            raise DataError(f"{path}: column `{name}` sample {k}: {why} ({values[k]}); refusing "
                            "to write what the readers refuse")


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


def write_csv(dataset: Dataset, path: PathLike, *, exact: bool = False) -> Path:
    """Write a dataset as CSV, atomically and deterministically.

    ``time`` is written with ``%.6f`` (more decimals for sample times below 0.1 ms), the
    signals with ``%.9g``, or with ``exact`` as the shortest text that reads back to the same
    double. The parent directory is created if needed.

    Parameters
    ----------
    dataset : Dataset
        Finite data with at least one sample.
    path : path-like
        Target file.
    exact : bool
        Keep every bit of the signals (``predict``'s model outputs), not nine digits.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    DataError
        Naming ``path`` when its directory cannot be created or written, an empty dataset,
        or a column that cannot be written (bad name, non-finite value).
    """
    path = Path(path)
    ensure_writable_dir(path.parent, argument="path")
    atomic_write_text(path, _csv_text(dataset, path, exact=exact))
    return path


def _csv_text(dataset: Dataset, path: Path, *, exact: bool = False) -> str:
    """The CSV text :func:`write_csv` writes to ``path`` (named in its errors)."""
    _check_writable(dataset, path)
    names = ["time", *dataset.columns]
    values = np.column_stack([dataset.time, *dataset.signals.values()])
    return io_csv.format_csv(names, values, time_decimals=_time_decimals(dataset), exact=exact)


def write_mdf(dataset: Dataset, path: PathLike) -> Path:
    """Write a dataset as an MDF 4.10 file (one group, float64 channels with units), atomically.

    Parameters
    ----------
    dataset : Dataset
        Finite data with at least one sample.
    path : path-like
        Target file, conventionally ``.mf4``.

    Returns
    -------
    Path
        ``path``; a :class:`~ebs_surrogate.errors.DataError` as for :func:`write_csv`.
    """
    path = Path(path)
    ensure_writable_dir(path.parent, argument="path")
    _check_writable(dataset, path)
    atomic_write_bytes(path, io_mdf.mdf_bytes(path, dataset.time, dataset.signals, dataset.units))
    return path


def write_manifest(
    directory: PathLike,
    datasets: Mapping[str, Dataset] | Dataset,
    *,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``manifest.json`` describing data files in ``directory``, atomically.

    Parameters
    ----------
    directory : path-like
        Directory of the data files (created if needed).
    datasets : mapping of file name to Dataset, or one Dataset
        The files described; a single dataset is listed under its name. A name without a
        suffix gets ``.csv`` (``{"train": ds}`` describes ``train.csv``). All must share one
        sample time.
    extra : dict, optional
        More top-level JSON entries (e.g. ``{"seed": 0}``); may not replace
        ``sample_time``, ``signals`` or ``files``.

    Returns
    -------
    Path
        The manifest path. Content: ``sample_time`` (s), ``signals`` (name -> ``unit`` and,
        for known signals, ``description``), ``files`` (name -> ``columns``, ``duration``,
        ``n_samples``), plus ``extra``; keys sorted, 2-space indent.
    """
    directory = ensure_writable_dir(directory, argument="directory")
    target = directory / MANIFEST_NAME
    atomic_write_text(target, _manifest_text(directory, datasets, extra))
    return target


def write_csv_set(
    directory: PathLike,
    datasets: Mapping[str, Dataset],
    *,
    extra: dict[str, Any] | None = None,
) -> list[Path]:
    """Write each dataset as ``<name>.csv`` in ``directory`` (a name with a suffix as it is)
    and ``manifest.json`` describing them, as one set: all the files, or none.

    The files are those of :func:`write_csv` and :func:`write_manifest`, byte for byte; they
    replace their previous versions together, the manifest last.  Bad data, a target that is a
    directory, a full disk or an interrupt leave every file in ``directory`` as it was.

    Returns
    -------
    list of Path
        The files written, the manifest last.
    """
    directory = ensure_writable_dir(directory, argument="directory")
    files = {directory / (name if Path(name).suffix else f"{name}.csv"): ds
             for name, ds in datasets.items()}
    texts = {path: _csv_text(ds, path) for path, ds in files.items()}
    texts[directory / MANIFEST_NAME] = _manifest_text(directory, datasets, extra)
    atomic_write_texts(texts)
    return list(texts)


def _manifest_text(
    directory: Path,
    datasets: Mapping[str, Dataset] | Dataset,
    extra: dict[str, Any] | None,
) -> str:
    """The JSON text :func:`write_manifest` writes in ``directory`` (named in its errors)."""
    if isinstance(datasets, Dataset):
        datasets = {datasets.name or "data": datasets}
    datasets = {name if Path(name).suffix else f"{name}.csv": ds for name, ds in datasets.items()}
    if not datasets:
        raise DataError(f"datasets: none given to describe in {directory / MANIFEST_NAME}",
                        argument="datasets")
    steps = {fname: ds.sample_time for fname, ds in datasets.items()}
    first_name, first = next(iter(steps.items()))
    for fname, step in steps.items():
        if abs(step - first) > 1e-6 * first:
            raise DataError(
                f"datasets: {fname} has sample time {step:.6g} s but "
                f"{first_name} has {first:.6g} s; one manifest needs one sample time",
                argument="datasets",
            )
    signals: dict[str, dict[str, str]] = {}
    for fname, ds in datasets.items():
        for name in ds.columns:
            unit = ds.units.get(name, "")
            if name in signals and signals[name]["unit"] != unit:
                raise DataError(
                    f"datasets: {fname}: signal `{name}` has unit {unit!r}, "
                    f"another file has {signals[name]['unit']!r}",
                    argument="datasets",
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
        return json.dumps(doc, sort_keys=True, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise DataError(f"extra: not JSON-serialisable ({exc})") from None
