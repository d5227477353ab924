"""Read and write raw channels of ASAM MDF files through asammdf (imported lazily)."""

from __future__ import annotations

import gc
import io
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from ..errors import DataError
from .container import unusable_value

__all__ = ["RawChannel", "load_channels", "list_channels", "mdf_bytes"]

#: One channel as stored: (time stamps in s, samples, unit).
RawChannel = tuple[np.ndarray, np.ndarray, str]

_SHOW = 8  # available channel names listed in a "not found" message


def _asammdf(path: Path) -> ModuleType:
    try:
        import asammdf
    except ImportError:
        raise DataError(
            f"{path}: MDF support needs asammdf; pip install 'ebs-surrogate[mdf]'"
        ) from None
    return asammdf


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _open(path: Path) -> Any:
    asammdf = _asammdf(path)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    if path.is_dir():
        raise DataError(f"{path}: is a directory, expected an MDF file")
    if not path.is_file():
        raise DataError(f"{path}: not a regular file, expected an MDF file")
    if path.stat().st_size == 0:
        raise DataError(f"{path}: empty file, expected an MDF file")
    hook = sys.unraisablehook
    sys.unraisablehook = _quiet_asammdf(hook)
    try:
        try:
            return asammdf.MDF(path)
        except Exception as exc:  # asammdf raises many types on corrupt input
            message = _one_line(exc)
        # The half-built MDF object goes here, and its __del__ fails on the file it never
        # opened: asammdf's noise, kept off the user's terminal (the error below says it all).
        gc.collect()
    finally:
        sys.unraisablehook = hook
    raise DataError(f"{path}: not a readable MDF file ({message})")


def _quiet_asammdf(hook: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """An unraisable-exception hook that drops those of asammdf objects, forwards the rest."""
    def quiet(info: Any) -> Any:
        owner = getattr(info, "object", None)
        if str(getattr(owner, "__module__", "") or "").startswith("asammdf"):
            return None
        return hook(info)
    return quiet


def _names(mdf: Any) -> list[str]:
    masters: set[str] = set()
    for group, index in getattr(mdf, "masters_db", {}).items():
        try:
            masters.add(mdf.groups[group].channels[index].name)
        except (AttributeError, IndexError, KeyError):
            continue
    return sorted(name for name in mdf.channels_db if name not in masters)


def list_channels(path: Path) -> list[str]:
    """Return the sorted names of the non-master channels of an MDF file."""
    mdf = _open(path)
    try:
        return _names(mdf)
    finally:
        mdf.close()


def load_channels(path: Path, channels: Sequence[str]) -> dict[str, RawChannel]:
    """Read the named channels of an MDF file, each on its own time base.

    Parameters
    ----------
    path : Path
        MDF 3 or 4 file.
    channels : sequence of str
        Channel names.  A name in several groups (a signal logged at two rates, say) is read
        from the group with the most samples, the first of those on a tie.

    Returns
    -------
    dict of str to (timestamps, samples, unit)
        Per channel: strictly increasing time stamps (s), finite float64 samples of the same
        shape, and the unit stored in the file (may be ``""``).

    Raises
    ------
    DataError
        Missing, empty or corrupt file; a channel missing, non-numeric, non-finite or with
        time stamps that do not increase.
    """
    mdf = _open(path)
    try:
        out: dict[str, RawChannel] = {}
        for name in channels:
            if name not in mdf.channels_db:
                names = _names(mdf)
                shown = ", ".join(names[:_SHOW]) + (", ..." if len(names) > _SHOW else "")
                raise DataError(
                    f"{path}: channel `{name}` not found; available ({len(names)}): {shown}"
                )
            group, index = _densest(mdf, name)
            try:
                sig = mdf.get(name, group=group, index=index)
            except Exception as exc:  # corrupt data blocks surface here
                raise DataError(
                    f"{path}: channel `{name}`: cannot read ({_one_line(exc)})"
                ) from None
            out[name] = _check_channel(path, name, sig)
        return out
    finally:
        mdf.close()


def _densest(mdf: Any, name: str) -> tuple[int, int]:
    """``(group, index)`` of the occurrence of ``name`` whose group has the most samples."""
    places = list(mdf.channels_db[name])
    if len(places) == 1:
        return places[0]
    cycles = [int(getattr(mdf.groups[g].channel_group, "cycles_nr", 0)) for g, _ in places]
    return places[cycles.index(max(cycles))]


def _check_channel(path: Path, name: str, sig: Any) -> RawChannel:
    samples = np.asarray(sig.samples)
    stamps = np.asarray(sig.timestamps, dtype=float)
    if samples.ndim != 1 or samples.dtype.kind not in "biuf":
        raise DataError(
            f"{path}: channel `{name}` is not a numeric scalar channel "
            f"(dtype {samples.dtype}, shape {samples.shape})"
        )
    values = samples.astype(float)
    if values.shape[0] < 2:
        raise DataError(f"{path}: channel `{name}` has {values.shape[0]} samples, need >= 2")
    unusable = unusable_value(values)
    if unusable is not None:
        k, why = unusable
        raise DataError(f"{path}: channel `{name}` sample {k}: {why} ({values[k]})")
    steps = np.diff(stamps)
    bad = np.flatnonzero(~(steps > 0))
    if bad.size or not np.isfinite(stamps).all():
        k = int(bad[0]) + 1 if bad.size else 0
        raise DataError(
            f"{path}: channel `{name}` sample {k}: time stamps not strictly increasing "
            f"({float(stamps[k])!r} s)"
        )
    unit = sig.unit if isinstance(sig.unit, str) else ""
    return stamps, values, unit


def mdf_bytes(
    path: Path, time: np.ndarray, signals: Mapping[str, np.ndarray], units: Mapping[str, str]
) -> bytes:
    """Encode signals on one time base as an MDF 4.10 file (one group, float64 channels).

    ``path`` is only used in messages.
    """
    asammdf = _asammdf(path)
    mdf = asammdf.MDF(version="4.10")
    try:
        sigs = [
            asammdf.Signal(
                np.asarray(values, dtype=float), time, name=name, unit=units.get(name, "")
            )
            for name, values in signals.items()
        ]
        mdf.append(sigs, comment="ebs-surrogate", common_timebase=True)
        buffer = io.BytesIO()
        mdf.save(buffer, overwrite=True)
        return buffer.getvalue()
    finally:
        mdf.close()
