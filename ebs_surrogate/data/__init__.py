"""Data I/O: the :class:`Dataset` container, time-base resampling, readers and writers.

* :mod:`.container` — :class:`Dataset`, :func:`resample`, :func:`split`, :func:`require_signals`;
* :mod:`.resampling` — time-base arithmetic (:func:`rounded_step`, :func:`uniform_grid`);
* :mod:`.readers` — :func:`read_csv` (with its manifest), :func:`read_mdf`, :func:`read_dataset`;
* :mod:`.writers` — :func:`write_csv`, :func:`write_mdf`, :func:`write_manifest`,
  :func:`write_csv_set`;
* :mod:`.io_csv`, :mod:`.io_mdf` — raw CSV parsing/formatting and MDF access (asammdf).
"""

from __future__ import annotations

from .container import JITTER_TOLERANCE, Dataset, require_signals, resample, split
from .readers import MANIFEST_NAME, read_csv, read_dataset, read_manifest, read_mdf
from .resampling import rounded_step, uniform_grid
from .writers import write_csv, write_csv_set, write_manifest, write_mdf

__all__ = [
    "Dataset",
    "read_csv",
    "read_mdf",
    "read_dataset",
    "read_manifest",
    "write_csv",
    "write_mdf",
    "write_manifest",
    "write_csv_set",
    "resample",
    "split",
    "require_signals",
    "uniform_grid",
    "rounded_step",
    "MANIFEST_NAME",
    "JITTER_TOLERANCE",
]
