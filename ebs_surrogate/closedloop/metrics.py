"""Closed-loop response metrics: step response (python-control's ``step_info``) and tracking.

Step metrics (:func:`step_metrics`) use :func:`control.step_info` on the response shifted to
start at zero; tracking metrics (:func:`tracking_metrics`) integrate the error over a window.
"""

from __future__ import annotations

import math
from typing import Any

import control
import numpy as np

from ..errors import DataError

__all__ = ["step_metrics", "tracking_metrics", "STEP_METRICS", "TRACKING_METRICS"]

#: Names (and units) of the metrics :func:`step_metrics` returns.
STEP_METRICS: dict[str, str] = {
    "dead_time": "s",
    "rise_time": "s",
    "t90": "s",
    "overshoot": "%",
    "settling_time": "s",
    "steady_state_error": "bar",
}
#: Names (and units) of the metrics :func:`tracking_metrics` returns.
TRACKING_METRICS: dict[str, str] = {
    "iae": "bar*s",
    "rms_error": "bar",
    "max_error": "bar",
    "peak_command_rate": "mm/s",
    "min_pressure": "bar",
}


def step_metrics(
    time: Any,
    y: Any,
    *,
    t_step: float,
    initial: float,
    final: float,
    dead_band: float = 0.05,
    settling_threshold: float = 0.02,
) -> dict[str, float]:
    """Response metrics of a step of the reference from ``initial`` to ``final``.

    Parameters
    ----------
    time : array_like of shape (n,)
        Sample times in s.
    y : array_like of shape (n,)
        Measured response (bar).
    t_step : float
        Time of the reference step in s; samples before it are ignored.
    initial, final : float
        Reference before and after the step (bar); ``final != initial``.
    dead_band : float
        Fraction of the step the response must leave before the dead time ends.
    settling_threshold : float
        Settling band as a fraction of the step (2 % by default).

    Returns
    -------
    dict
        ``dead_time`` (s, first time ``|y - initial|`` exceeds ``dead_band`` of the step),
        ``rise_time`` (s, 10–90 %), ``t90`` (s, step to first 90 % crossing), ``overshoot``
        (% of the step beyond ``final``), ``settling_time`` (s, step to entering the 2 % band for
        good), ``steady_state_error`` (bar, ``final`` minus the mean of the last 10 % of the
        window).  A response that never gets there gives ``nan`` (and ``inf`` for ``t90`` and
        ``settling_time``).
    """
    t = np.asarray(time, dtype=float)
    yy = np.asarray(y, dtype=float)
    if t.shape != yy.shape or t.ndim != 1:
        raise DataError(f"`y` has shape {yy.shape}, expected {t.shape} (the shape of `time`)")
    amp = float(final) - float(initial)
    if amp == 0.0:
        raise DataError("`final` equals `initial`: a step needs a non-zero amplitude")
    sel = t >= t_step - 1e-12
    if np.count_nonzero(sel) < 3:
        raise DataError(f"fewer than 3 samples after `t_step` = {t_step} s")
    tt = t[sel] - t[sel][0]
    dy = yy[sel] - float(initial)
    frac = dy / amp
    out: dict[str, float] = {}
    left = np.nonzero(np.abs(frac) >= dead_band)[0]
    out["dead_time"] = float(tt[left[0]]) if left.size else math.nan
    reached = np.nonzero(frac >= 0.9)[0]
    out["t90"] = float(tt[reached[0]]) if reached.size else math.inf
    if reached.size:
        info = control.step_info(
            dy, tt, final_output=amp, SettlingTimeThreshold=settling_threshold
        )
        out["rise_time"] = float(info["RiseTime"])
        out["overshoot"] = float(info["Overshoot"])
        out["settling_time"] = float(info["SettlingTime"])
        if not np.isfinite(out["settling_time"]):
            out["settling_time"] = math.inf
    else:
        out["rise_time"] = math.nan
        out["overshoot"] = 0.0 if np.all(frac <= 1.0) else math.nan
        out["settling_time"] = math.inf
    tail = max(1, int(0.1 * dy.size))
    out["steady_state_error"] = float(final) - float(np.mean(yy[sel][-tail:]))
    return out


def tracking_metrics(
    time: Any,
    reference: Any,
    y: Any,
    command: Any,
    *,
    t_start: float = 0.0,
) -> dict[str, float]:
    """Tracking-error metrics over the window ``time >= t_start``.

    Parameters
    ----------
    time : array_like of shape (n,)
        Sample times in s (uniform).
    reference, y : array_like of shape (n,)
        Reference and measured pressure in bar.
    command : array_like of shape (n,)
        Plunger command in mm.
    t_start : float
        Start of the evaluation window in s.

    Returns
    -------
    dict
        ``iae`` (bar·s), ``rms_error`` and ``max_error`` (bar), ``peak_command_rate``
        (mm/s, largest ``|du/dt|`` between samples), ``min_pressure`` (bar).
    """
    t = np.asarray(time, dtype=float)
    arrays = [np.asarray(a, dtype=float) for a in (reference, y, command)]
    for name, a in zip(("reference", "y", "command"), arrays, strict=True):
        if a.shape != t.shape or t.ndim != 1:
            raise DataError(f"`{name}` has shape {a.shape}, expected {t.shape}")
    sel = t >= t_start - 1e-12
    if np.count_nonzero(sel) < 2:
        raise DataError(f"fewer than 2 samples after `t_start` = {t_start} s")
    r, yy, u = (a[sel] for a in arrays)
    ts = t[sel]
    e = r - yy
    dt = np.diff(ts)
    return {
        "iae": float(np.sum(np.abs(e[1:]) * dt)),
        "rms_error": float(np.sqrt(np.mean(e**2))),
        "max_error": float(np.max(np.abs(e))),
        "peak_command_rate": float(np.max(np.abs(np.diff(u)) / dt)),
        "min_pressure": float(np.min(yy)),
    }
