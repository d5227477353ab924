"""Figures of the identification study (the paper's Figures 3-10), drawn from result objects."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from ..data import Dataset  # noqa: E402
from ..fileio import atomic_open  # noqa: E402
from .paper_study import PaperStudy  # noqa: E402

__all__ = [
    "plot_record",
    "plot_model_vs_data",
    "plot_errors",
    "write_paper_figures",
    "save_figure",
]

_LABELS = {
    "pedal_travel": "pedal travel [mm]",
    "mc_pressure": "MC pressure [bar]",
    "actuator_volume": "actuator volume [cm³]",
    "actuator_pressure": "actuator pressure [bar]",
    "plunger_cmd": "plunger command [mm]",
}


def save_figure(fig: Figure, path: Path, *, dpi: int = 110) -> Path:
    """Save ``fig`` as PNG atomically and close it."""
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi)
    plt.close(fig)
    return path


def _window(ds: Dataset, window: tuple[float, float] | None) -> np.ndarray:
    if window is None:
        return np.ones(ds.n_samples, dtype=bool)
    return (ds.time >= window[0]) & (ds.time <= window[1])


def plot_record(ds: Dataset, signals: list[str], *, title: str = "") -> Figure:
    """One panel per signal of a data record against time (the paper's Figures 5 and 9)."""
    fig, axes = plt.subplots(len(signals), 1, figsize=(9, 1.8 * len(signals) + 0.6),
                             sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], signals, strict=True):
        ax.plot(ds.time, ds[name], lw=0.8, color="0.2")
        ax.set_ylabel(_LABELS.get(name, name), fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title or ds.name)
    fig.tight_layout()
    return fig


def plot_model_vs_data(
    ds: Dataset,
    outputs: tuple[str, ...],
    predictions: dict[str, np.ndarray],
    *,
    window: tuple[float, float] | None = None,
    title: str = "",
) -> Figure:
    """Measured outputs with one or more model predictions overlaid (Figures 3/4, 6/7, 10).

    Parameters
    ----------
    predictions : dict of str to ndarray of shape (n_samples, n_outputs)
        Free-run predictions by label (e.g. ``"n = 2"``).
    window : (float, float), optional
        Time window to magnify, in seconds.
    """
    sel = _window(ds, window)
    fig, axes = plt.subplots(len(outputs), 1, figsize=(9, 2.4 * len(outputs) + 0.6),
                             sharex=True, squeeze=False)
    for j, (ax, name) in enumerate(zip(axes[:, 0], outputs, strict=True)):
        ax.plot(ds.time[sel], ds[name][sel], lw=1.6, color="0.6", label="data")
        for label, Y in predictions.items():
            ax.plot(ds.time[sel], Y[sel, j], lw=0.9, label=label)
        ax.set_ylabel(_LABELS.get(name, name), fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_errors(ds: Dataset, outputs: tuple[str, ...], Y: np.ndarray, *, title: str = "") -> Figure:
    """Data minus model for each output against time (Figure 8)."""
    fig, axes = plt.subplots(len(outputs), 1, figsize=(9, 2.0 * len(outputs) + 0.6),
                             sharex=True, squeeze=False)
    for j, (ax, name) in enumerate(zip(axes[:, 0], outputs, strict=True)):
        ax.plot(ds.time, ds[name] - Y[:, j], lw=0.7, color="C3")
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_ylabel("error " + _LABELS.get(name, name), fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _busy_window(ds: Dataset, signal: str, length: float) -> tuple[float, float]:
    """A window of ``length`` seconds around the fastest change of ``signal``."""
    rate = np.abs(np.gradient(ds[signal], ds.time))
    t_mid = float(ds.time[int(np.argmax(rate))])
    start = max(float(ds.time[0]), t_mid - 0.3 * length)
    return start, start + length


def write_paper_figures(study: PaperStudy, out_dir: Path, *, n_best: int = 4) -> dict[str, Path]:
    """Write the Figures 3-10 analogues as PNG files into ``out_dir``; return them by key."""
    out_dir.mkdir(parents=True, exist_ok=True)
    outs = study.outputs
    train = study.train
    files: dict[str, Path] = {}
    inputs = ["pedal_travel", "mc_pressure"]
    best = n_best if n_best in study.models else max(study.models)
    compare = {f"n = {n}": study.predictions[n]["train"] for n in (2, best) if n in study.models}
    win = _busy_window(train, "actuator_pressure", 4.0)
    figs: list[tuple[str, Any]] = [
        ("fig03_04_n2_vs_n4", plot_model_vs_data(
            train, outs, compare, window=win,
            title=f"Training data: n = 2 vs n = {best} MFs per input (free run)")),
        ("fig05_training_data", plot_record(train, inputs + list(outs), title="Training data")),
        ("fig06_identified", plot_model_vs_data(
            train, outs, {f"CANFIS n = {best}": study.predictions[best]["train"]},
            title=f"Identified outputs, training data (n = {best})")),
        ("fig07_magnified", plot_model_vs_data(
            train, outs, {f"CANFIS n = {best}": study.predictions[best]["train"]},
            window=(win[0], win[0] + 1.0), title="Magnification")),
        ("fig08_errors", plot_errors(
            train, outs, study.predictions[best]["train"],
            title=f"Error (data - model), training data (n = {best})")),
    ]
    for name, ds in study.validation.items():
        figs.append((f"fig09_{name}_data", plot_record(ds, inputs + list(outs),
                                                       title=f"Validation data {name}")))
        figs.append((f"fig10_{name}_outputs", plot_model_vs_data(
            ds, outs, {f"n = {n}": study.predictions[n][name]
                       for n in (2, best) if n in study.models},
            title=f"Validation {name}: data and model outputs (free run)")))
    for key, fig in figs:
        files[key] = save_figure(fig, out_dir / f"{key}.png")
    study.figures.update(files)
    return files
