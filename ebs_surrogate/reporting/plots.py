"""Matplotlib figures drawn from result objects (no numerics, no ``plt.show()``).

Functions take a result and an optional ``ax`` (or ``axes``); without one they make an Agg
:class:`~matplotlib.figure.Figure` (no pyplot state) and return the axes they drew on.

Names from the user (scenario files, controller and plant names, messages) are drawn as plain
text, never as mathtext (a ``$`` in a file name is a dollar sign); finite values too large for
matplotlib's axis arithmetic (beyond ``PLOT_LIMIT`` in magnitude, a command of 1e308 mm) are
drawn at the limit, non-finite ones are left out.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ..closedloop.harness import ClosedLoopResult

__all__ = ["new_figure", "save_figure", "write_figure", "plot_closed_loop",
           "plot_fidelity_overlay", "PLOT_LIMIT"]

#: Largest magnitude drawn as it is: matplotlib's margins and tick steps overflow near the
#: largest float (``arange: cannot compute length`` for 1e308).
PLOT_LIMIT = 1e300


def _plottable(values: Any) -> np.ndarray:
    """``values`` as floats, finite ones clipped to +-``PLOT_LIMIT``, the others nan."""
    y = np.asarray(values, dtype=float)
    return np.where(np.isfinite(y), np.clip(y, -PLOT_LIMIT, PLOT_LIMIT), np.nan)


def _plain_legend(ax: Axes, **kwargs: Any) -> None:
    """``ax.legend(**kwargs)`` with its labels drawn as plain text."""
    for text in ax.legend(**kwargs).get_texts():
        text.set_parse_math(False)


def new_figure(nrows: int = 1, *, figsize: tuple[float, float] = (8.0, 5.0)) -> tuple[Figure, Any]:
    """An Agg figure with ``nrows`` stacked axes sharing x (no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def save_figure(fig: Figure, path: str | Path, *, dpi: int = 110) -> None:
    """Write ``fig`` as PNG to ``path`` atomically."""
    from ..fileio import atomic_open

    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi)


def write_figure(draw: Callable[[], Figure], path: str | Path) -> str | None:
    """Write the figure ``draw()`` makes to ``path`` (PNG, atomically).

    Returns
    -------
    str or None
        None, or why the figure could not be drawn, in one line (``PATH not written: ...``);
        no file is left at ``path`` then (an earlier one would not match).  A figure is no
        reason to lose the results it shows: the caller writes them first and goes on.

    Raises
    ------
    DataError or OSError
        If the file cannot be written (a full disk): an error, as for any other file.
    """
    from ..errors import EbsError

    try:
        save_figure(draw(), path)
    except (OSError, EbsError):
        raise
    except Exception as exc:  # matplotlib failing on what it was given
        Path(path).unlink(missing_ok=True)
        first = (str(exc).strip().splitlines() or [""])[0]
        return f"{path} not written: the figure could not be drawn ({type(exc).__name__}: {first})"
    return None


def plot_closed_loop(
    result: ClosedLoopResult, axes: Sequence[Axes] | None = None, *, title: str | None = None
) -> Sequence[Axes]:
    """Reference and pressure (top), plunger command (bottom) of one closed-loop run.

    Parameters
    ----------
    result : ClosedLoopResult
        The run.
    axes : sequence of two Axes, optional
        Where to draw; a new figure is made if omitted.
    title : str, optional
        Figure title (default: scenario, controller and plant).

    Returns
    -------
    sequence of Axes
    """
    if axes is None:
        _, axes = new_figure(2)
    ax_p, ax_u = axes[0], axes[1]
    t = result.time
    ax_p.plot(t, _plottable(result.reference), "k--", lw=1.0, label="reference")
    ax_p.plot(t, _plottable(result.pressure), lw=1.2, label="actuator_pressure")
    ax_p.set_ylabel("pressure [bar]")
    ax_p.legend(loc="best", fontsize="small")
    ax_p.grid(True, alpha=0.3)
    ax_u.plot(t, _plottable(result.command), lw=1.0, color="tab:orange", label="plunger_cmd")
    ax_u.set_ylabel("plunger_cmd [mm]")
    ax_u.set_xlabel("time [s]")
    ax_u.grid(True, alpha=0.3)
    if not result.ok:
        ax_p.axvline(t[-1] if t.size else 0.0, color="r", lw=1.0)
        ax_p.text(0.01, 0.95, result.message, transform=ax_p.transAxes, color="r",
                  va="top", fontsize="small", parse_math=False)
    label = title or f"{result.scenario} - {result.controller} controller - {result.plant}"
    ax_p.set_title(label, fontsize="medium", parse_math=False)
    return axes


def plot_fidelity_overlay(
    results: Mapping[str, ClosedLoopResult], ax: Axes | None = None, *, title: str = ""
) -> Axes:
    """Pressure responses of several plants under the same scenario, overlaid.

    Parameters
    ----------
    results : mapping of label to ClosedLoopResult
        E.g. ``{"physics": r1, "surrogate": r2}``; the first one's reference (the pressure
        demand) is drawn too.
    ax : Axes, optional
        Where to draw.
    title : str
        Axes title.
    """
    if ax is None:
        _, axes = new_figure(1)
        ax = axes[0]
    first = True
    for label, res in results.items():
        if first:
            ax.plot(res.time, _plottable(res.reference), "k--", lw=1.0, label="demand")
            first = False
        ax.plot(res.time, _plottable(res.pressure), lw=1.2, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("actuator_pressure [bar]")
    ax.grid(True, alpha=0.3)
    _plain_legend(ax, loc="best", fontsize="small")
    if title:
        ax.set_title(title, fontsize="medium", parse_math=False)
    return ax
