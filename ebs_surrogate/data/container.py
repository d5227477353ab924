"""The :class:`Dataset` container (named signals with units on one time base) and its operations.

Reading and writing files is in :mod:`.readers` and :mod:`.writers`; time-base arithmetic in
:mod:`.resampling`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import DataError
from .resampling import bridged_gaps, check_rate, rounded_step, uniform_grid

__all__ = ["Dataset", "resample", "split", "require_signals", "JITTER_TOLERANCE", "MAX_MAGNITUDE",
           "unusable_value"]

#: Largest allowed deviation of a time step from the median step, relative to the median.
JITTER_TOLERANCE = 0.01

#: Largest magnitude of a value read from a data file.  The fits square the data and sum the
#: squares (and products of them); far larger values overflow double precision there (1e154
#: squared is the largest double), so such a value (a logger's fill value, a corrupt sample) is
#: refused on reading.  No physical brake signal comes near it in any unit.
MAX_MAGNITUDE = 1e100


def unusable_value(values: np.ndarray) -> tuple[int, str] | None:
    """The flat index of the first value that is not finite or exceeds :data:`MAX_MAGNITUDE`,
    with the reason in words (``"not a finite number"``), or None if every value is usable."""
    bad = np.flatnonzero(~(np.abs(values) <= MAX_MAGNITUDE))
    if not bad.size:
        return None
    k = int(bad[0])
    if np.isfinite(values.flat[k]):
        return k, f"larger in magnitude than {MAX_MAGNITUDE:g}"
    return k, "not a finite number"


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
        The sample time the data were taken with (a manifest's ``sample_time``, the readers'
        ``sample_time``, or ``1 / rate`` after resampling); see :attr:`sample_time`.
    notes : tuple of str, optional
        What reading or resampling did to the data that a user should hear of (a gap in the
        time stamps bridged by a straight line); the command line prints each as a WARNING.
    header : tuple of str, optional
        Every signal column of the file the data were read from, where only some were parsed
        (``read_csv(keep=...)``); a message about a missing signal lists these.  Empty: the
        signals are all the file had.

    Notes
    -----
    A dataset derived from another is ``dataclasses.replace(dataset, field=...)``: the fields
    not named are carried over, and the copy is checked like a new dataset.
    """

    time: np.ndarray
    signals: Mapping[str, np.ndarray]
    units: Mapping[str, str] = field(default_factory=dict)
    name: str = ""
    nominal_sample_time: float | None = None
    notes: tuple[str, ...] = ()
    header: tuple[str, ...] = ()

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
        object.__setattr__(self, "header", tuple(self.header))

    def _where(self) -> str:
        return self.name or "dataset"

    def _listed(self) -> str:
        """What the data have, for a message about a missing signal: every column of the file
        where only some were read."""
        return ", ".join(self.header or self.columns)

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
        time column of 1 kHz data gives exactly ``0.001``, not ``0.0009999999999994458``
        (jittered stamps: their least-squares step, to the digits it is known to).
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
                f"{self._where()}: unknown signal `{name}`; found: {self._listed()}"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self.signals

    def select(self, names: Iterable[str]) -> Dataset:
        """Return a dataset with only the named signals, in the given order."""
        names = list(names)
        return replace(self, signals={n: self[n] for n in names})

    def matrix(self, names: Iterable[str]) -> np.ndarray:
        """Stack the named signals as columns of an array of shape (n_samples, len(names))."""
        return np.column_stack([self[n] for n in names])

    def slice(self, start: int, stop: int | None = None) -> Dataset:
        """Return samples ``start:stop`` as a new dataset."""
        sl = np.s_[start:stop]
        return replace(self, time=self.time[sl],
                       signals={k: v[sl] for k, v in self.signals.items()})

    def resample(self, rate: float) -> Dataset:
        """Return the signals linearly interpolated onto a uniform grid of ``rate`` Hz.

        See :func:`resample`.
        """
        return resample(self, rate)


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
    grid = uniform_grid(float(time[0]), float(time[-1]), rate, where=dataset._where())
    if grid.shape[0] < 2:
        raise DataError(
            f"{dataset._where()}: {dataset.duration:.6g} s at {rate:g} Hz gives fewer than "
            "2 samples"
        )
    signals = {k: np.interp(grid, time, v) for k, v in dataset.signals.items()}
    gaps = bridged_gaps(time, rate)
    notes = dataset.notes if gaps is None else (*dataset.notes, f"{dataset._where()}: {gaps}")
    return replace(dataset, time=grid, signals=signals, nominal_sample_time=1.0 / rate,
                   notes=notes)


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
        Same signals, units and name on the new time base, of sample time ``1 / rate``; a gap
        in the time stamps that the interpolation bridged is added to its ``notes``.
    """
    return _interpolate(dataset, check_rate(rate, "rate"))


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


def require_signals(dataset: Dataset, names: Iterable[str], *, argument: str,
                    what: str | None = None) -> None:
    """Raise unless every name is a signal of ``dataset``.

    Parameters
    ----------
    dataset : Dataset
        Data to check.
    names : iterable of str (or a single str)
        Required signal names.
    argument : str
        The caller's argument the names came from, used as the message prefix and as
        :attr:`~ebs_surrogate.errors.EbsError.argument` (``"inputs"``).
    what : str, optional
        The message prefix instead of ``argument``; it starts with ``argument``
        (``"preset actuator"``).

    Raises
    ------
    DataError
        ``"{what}: unknown signal `x`; {dataset.name} has: a, b, c"``.
    """
    wanted = [names] if isinstance(names, str) else list(names)
    missing = [n for n in wanted if n not in dataset.signals]
    if missing:
        label = "signal" if len(missing) == 1 else "signals"
        listed = ", ".join(f"`{m}`" for m in missing)
        raise DataError(
            f"{what or argument}: unknown {label} {listed}; {dataset._where()} has: "
            f"{dataset._listed()}", argument=argument
        )
