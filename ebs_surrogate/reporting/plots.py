"""Matplotlib figures drawn from result objects (no numerics, no ``plt.show()``).

Functions take a result and an optional ``ax`` (or ``axes``); without one they make an Agg
:class:`~matplotlib.figure.Figure` (no pyplot state) and return the axes they drew on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ..closedloop.harness import ClosedLoopResult

__all__ = ["new_figure", "save_figure", "plot_closed_loop", "plot_fidelity_overlay"]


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
    ax_p.plot(t, result.reference, "k--", lw=1.0, label="reference")
    ax_p.plot(t, result.pressure, lw=1.2, label="actuator_pressure")
    ax_p.set_ylabel("pressure [bar]")
    ax_p.legend(loc="best", fontsize="small")
    ax_p.grid(True, alpha=0.3)
    ax_u.plot(t, result.command, lw=1.0, color="tab:orange", label="plunger_cmd")
    ax_u.set_ylabel("plunger_cmd [mm]")
    ax_u.set_xlabel("time [s]")
    ax_u.grid(True, alpha=0.3)
    if not result.ok:
        ax_p.axvline(t[-1] if t.size else 0.0, color="r", lw=1.0)
        ax_p.text(0.01, 0.95, result.message, transform=ax_p.transAxes, color="r",
                  va="top", fontsize="small")
    label = title or f"{result.scenario} - {result.controller} controller - {result.plant}"
    ax_p.set_title(label, fontsize="medium")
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
            ax.plot(res.time, res.reference, "k--", lw=1.0, label="demand")
            first = False
        ax.plot(res.time, res.pressure, lw=1.2, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("actuator_pressure [bar]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    if title:
        ax.set_title(title, fontsize="medium")
    return ax
