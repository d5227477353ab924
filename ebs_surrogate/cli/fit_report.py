"""The lines ``train`` and ``evaluate`` print about a fitted model: the fit table, the output
limits, the range excursions, the stages of the fit and the structure hints."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

__all__ = ["fit_table", "limits_line", "excursion_lines", "FEEDBACK_NOTE_POINTS",
           "feedback_line", "delay_line", "fit_stages"]


def fit_table(records: Sequence[dict[str, Any]], units: dict[str, str]) -> list[str]:
    """Rows of fits: CANFIS and ARX, free run and one step, per record and output.

    ``guard`` counts the samples where the free-run guard acted, on the model and on its ARX
    (whose free-run fit is that of its guarded run too).  Where the ARX's run without the guard
    fits better, a line under the table gives that fit: the verdicts compare with the better.
    """
    from ..identification.evaluation import arx_baseline_fit, fit_text, format_fit

    wd = max([4] + [len(str(rec["data"])) for rec in records])
    wo = max([6] + [len(name) for rec in records for name in rec["outputs"]])
    head = (f"  {'data':<{wd}} {'output':<{wo}} {'free run':>9} {'ARX free':>9} "
            f"{'one-step':>9} {'ARX 1-st':>9}  guard (ARX)")
    lines = [head]
    plain: list[str] = []
    for rec in records:
        arx = rec.get("arx") or {}
        guard = f"{rec.get('guarded_samples', 0)}"
        if arx:
            guard += f" ({arx.get('guarded_samples', 0)})"
        for name, m in rec["outputs"].items():
            a_free = arx.get("outputs", {}).get(name) if arx else None
            a_one = arx.get("one_step", {}).get(name) if arx else None
            one = rec.get("one_step", {}).get(name)
            lines.append(
                f"  {str(rec['data']):<{wd}} {name:<{wo}} {fit_text(m)} {fit_text(a_free)}"
                f" {fit_text(one)} {fit_text(a_one)}  {guard}"
            )
            if a_free is not None and arx_baseline_fit(arx, name) != a_free["fit_percent"]:
                plain.append(f"{rec['data']} {name} "
                             f"{format_fit(arx_baseline_fit(arx, name)).strip()}")
    if plain:
        lines.append(f"  the ARX's free run without the guard fits better ({'; '.join(plain)}); "
                     "the verdicts compare with that")
    return lines


def limits_line(model: Any, records: Sequence[dict[str, Any]]) -> str | None:
    """The model's output limits and how many samples of ``records`` they held (or None)."""
    limits = model.limits_by_output()
    if not limits:
        return None
    parts = []
    for name, (lo, hi) in limits.items():
        unit = model.units.get(name, "")
        if lo > -math.inf:
            parts.append(f"{name} >= {lo:.4g} {unit}".rstrip())
        if hi < math.inf:
            parts.append(f"{name} <= {hi:.4g} {unit}".rstrip())
    held = sum(int(r.get("limited_samples", 0)) for r in records)
    total = sum(int(r.get("n_samples", 0)) for r in records)
    return (f"output limits (a saturation estimated on the training records, part of the "
            f"model): {', '.join(parts)}; they held {held} of {total} samples here")


def _range_digits(e: dict[str, Any]) -> int:
    """Significant digits that tell the four ends of an excursion apart: 4, more for a signal
    whose span is small against its offset (1e5 +- 8 needs 7)."""
    ends = [abs(float(e[k])) for k in ("min", "max", "lower", "upper")]
    span = float(e["upper"]) - float(e["lower"])
    if not (span > 0 and all(math.isfinite(v) for v in ends)) or max(ends) == 0:
        return 4
    ratio = max(ends) / span
    if not math.isfinite(ratio):  # a span too small to tell from the ends at all
        return 15
    return min(15, max(4, 4 + math.ceil(math.log10(ratio))))


def _percent(value: float) -> str:
    """A percentage with one decimal, in powers of ten from 1e5 on (not a 100-digit number)."""
    return f"{value:.1f}" if value < 1e5 else f"{value:.3g}"


def excursion_lines(record: dict[str, Any]) -> list[str]:
    """One line per regressor term that a scored record takes outside the training range."""
    lines = []
    for e in record.get("excursions", ()):
        g = f".{_range_digits(e)}g"
        lines.append(
            f"    {e['term']}: {e['min']:{g}} to {e['max']:{g}} in {record['data']}, trained on "
            f"{e['lower']:{g}} to {e['upper']:{g}} ({100 * e['below']:.2f} % of samples below, "
            f"{100 * e['above']:.2f} % above; at most {_percent(100 * e['beyond'])} % of the "
            "span outside)")
    return lines


#: a fed-back ARX must beat the static one by this many points of mean fit for the note
FEEDBACK_NOTE_POINTS = 5.0


def feedback_line(model: Any, records: Sequence[Any]) -> str | None:
    """A note when the outputs have dynamics a static map (no fed-back output) leaves out.

    Printed when the linear ARX with every output's ``y(k-1)`` fed back fits the training
    records at least :data:`FEEDBACK_NOTE_POINTS` better in free run than the static ARX of the
    model's own terms (:func:`~ebs_surrogate.identification.feedback_hint.feedback_gain`).
    """
    from ..identification.feedback_hint import feedback_gain

    gain = feedback_gain(model, records)
    if gain is None or not gain.fed_back_fit >= gain.static_fit + FEEDBACK_NOTE_POINTS:
        return None
    outs = ", ".join(f"{s}(k-1)" for s in model.structure.outputs)
    return (f"note: no output is fed back, so this model is a static map of its input terms; "
            f"a linear ARX with {outs} fed back fits the training data {gain.fed_back_fit:.2f} % "
            f"in free run against {gain.static_fit:.2f} % for the same without: if the process "
            "has dynamics of its own, train with --output-lags 1 (or 1,2)")


def delay_line(model: Any, records: Sequence[Any]) -> str | None:
    """A note when the inputs act after a dead time that ``u(k-1)`` leaves out.

    Printed when the linear ARX with every input term at the delay of lowest one-step residual
    fits the training records at least :data:`FEEDBACK_NOTE_POINTS` better in free run than the
    ARX with them at lag 1 (:func:`~ebs_surrogate.identification.delay_hint.delay_gain`).
    """
    from ..identification.delay_hint import delay_gain

    gain = delay_gain(model, records)
    if gain is None or not gain.delayed_fit >= gain.lag1_fit + FEEDBACK_NOTE_POINTS:
        return None
    d = gain.delay
    ins = ", ".join(f"{s}(k-{d})" for s in model.structure.inputs)
    return (f"note: a linear ARX with {ins} in place of the inputs at lag 1 fits the training "
            f"data {gain.delayed_fit:.2f} % in free run against {gain.lag1_fit:.2f} %: if the "
            f"process has a dead time, train with --input-lags {d} (or {d},{d + 1})")


def fit_stages(result: Any, fit: dict[str, Any], focus: str, picked_on: str) -> str:
    """The line ``train`` prints on how each stage of the fit ended and which iterate it kept.

    Parameters
    ----------
    result : FitResult
        The kept model's training result.
    fit : dict
        Its ``provenance["fit"]``.
    focus : str
        ``"simulation"`` or ``"prediction"``.
    picked_on : str
        The records whose free-run error picked the iterate ("validation records", ...).
    """
    stage = f"one-step fit: {result.message} after {result.n_iter} iterations"
    if focus != "simulation":
        if result.best_iter != result.n_iter:
            stage += f", kept iteration {result.best_iter} (lowest free-run/validation error)"
        return stage
    stage += (f"; free-run fit: {result.sim_message} after {fit['sim_n_iter']} iterations, "
              f"kept iteration {result.best_iter}")
    rejected = fit.get("rejected_pick")
    if rejected:
        pick = ("the ARX" if rejected["iteration"] == "ARX"
                else f"iteration {rejected['iteration']}")
        stage += (f", the last (the validation records picked {pick}, whose free run runs "
                  f"away on {', '.join(rejected['runs_away_on'])})")
    elif result.best_iter == 0 and fit["sim_n_iter"] > 0 and not fit.get("kept_arx"):
        stage += (f" (the one-step fit's solution: no free-run iterate ran freer on the "
                  f"{picked_on})")
    return stage
