"""Generate the C constants of a native FMU from a surrogate model (``ebs_model.h``/``.c``).

The hand-written C runtime in ``ebs_surrogate/fmu/native/`` (``ebs_freerun.c``, ``ebs_fmi2.c``)
reads every model-specific number from the two generated files: the premises folded as
:class:`ebs_surrogate.runtime.canfis.Evaluator` folds them (``inv_s = exp(-log_width)``,
``offset = -centre * inv_s``), the rule grid, the consequents, the regressor plan of
:class:`ebs_surrogate.runtime.narx.FreeRun` (including combined terms), the training ranges,
the guard bounds of :meth:`ebs_surrogate.runtime.narx.NarxModel.guard_bounds`, the output
limits, the initial outputs and the sample time. Doubles are printed with :func:`repr` (17
significant digits at most, shortest round-trip), so the C compiler reads back exactly the
doubles Python computed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..runtime.canfis import rule_grid
from ..runtime.narx import NarxModel

__all__ = ["c_double", "c_string", "generate_model_sources"]


# The constants ebs_model.c defines (their declarations in ebs_model.h, without the storage class).
MODEL_DECLARATIONS = (
    "const char *const ebs_input_names[];",
    "const char *const ebs_output_names[];",
    "const char *const ebs_initial_names[];",
    "const double ebs_input_start[];",
    "const double ebs_initial_outputs[];",
    "const int ebs_mf_input[];",
    "const double ebs_inv_s[];",
    "const double ebs_mf_offset[];",
    "const int ebs_rule_mf[][EBS_NX];",
    "const double ebs_consequents[][EBS_NX + 1][EBS_NY];",
    "const int ebs_plan_is_input[];",
    "const int ebs_plan_column[];",
    "const int ebs_plan_slot[];",
    "const int ebs_extra_count[];",
    "const int ebs_extra_term[];",
    "const int ebs_extra_is_input[];",
    "const int ebs_extra_column[];",
    "const int ebs_extra_slot[];",
    "const double ebs_extra_gain[];",
    "const double ebs_x_lower[];",
    "const double ebs_x_upper[];",
    "const double ebs_x_guard_lower[];",
    "const double ebs_x_guard_upper[];",
    "const double ebs_y_guard_lower[];",
    "const double ebs_y_guard_upper[];",
    "const double ebs_y_limit_lower[];",
    "const double ebs_y_limit_upper[];",
    "const double ebs_y_runaway_lower[];",
    "const double ebs_y_runaway_upper[];",
    "const double ebs_arx[EBS_NX + 1][EBS_NY];",
    "const int ebs_state_term[];",
    "const int ebs_fed_back[];",
)


def _internal_declarations() -> str:
    """ebs_model.h's declarations of the constants, with internal names (see INTERNAL_NAMES)."""
    names = [d.split("[")[0].split()[-1] for d in MODEL_DECLARATIONS]
    return "".join(f"#define {n} EBS_NAME({n})\n" for n in names) + "\n" + "".join(
        f"EBS_INTERNAL {d}\n" for d in MODEL_DECLARATIONS)


# The runtime's own names are not part of the FMU's interface: a host compiler given only
# `<SourceFiles>` (FMPy's build, a tool's source import) exports every external symbol, and a
# second FMU loaded with RTLD_GLOBAL, or linked into the same program, would then bind to the
# first one's model. So every name is hidden from the shared library's symbol table (GCC and
# clang on ELF and Mach-O) and, when the FMU is compiled with FMI2_FUNCTION_PREFIX (FMI 2.0,
# 2.1.1: several source-code FMUs in one program), prefixed like the FMI functions.
INTERNAL_NAMES = """\
/* The runtime's own names: hidden from the library's symbol table (GCC, clang) and, with
 * FMI2_FUNCTION_PREFIX, prefixed like the FMI functions, so that several FMUs share a process
 * or a program without binding to each other's model. */
#if defined(__GNUC__) && !defined(_WIN32) && !defined(__CYGWIN__)
#define EBS_INTERNAL extern __attribute__((visibility("hidden")))
#else
#define EBS_INTERNAL extern
#endif
#ifdef FMI2_FUNCTION_PREFIX
#define EBS_PASTE_(a, b) a##b
#define EBS_PASTE(a, b) EBS_PASTE_(a, b)
#define EBS_NAME(name) EBS_PASTE(FMI2_FUNCTION_PREFIX, name)
#else
#define EBS_NAME(name) name
#endif
"""


def c_double(value: float) -> str:
    """C99 literal of a double that reads back bit for bit (``INFINITY`` for infinities)."""
    v = float(value)
    if math.isnan(v):
        raise ValueError("a model constant is NaN")
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    text = repr(v)
    return text if text[0] != "-" else f"({text})"


def c_string(text: str) -> str:
    """C string literal of ``text`` (UTF-8; quotes, backslashes and non-ASCII escaped)."""
    out = []
    for byte in text.encode("utf-8"):
        ch = chr(byte)
        if ch in '"\\':
            out.append("\\" + ch)
        elif 32 <= byte < 127 and ch != "?":
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def _array(ctype: str, name: str, values: Sequence[Any], fmt: Any) -> str:
    """A padded (never empty) constant array definition."""
    items = [fmt(v) for v in values] or ["0"]  # C99 has no empty arrays
    body = ",\n    ".join(", ".join(items[i : i + 4]) for i in range(0, len(items), 4))
    return f"const {ctype} {name}[{len(items)}] = {{\n    {body}\n}};\n"


def generate_model_sources(
    model: NarxModel, *, identifier: str, guid: str
) -> dict[str, str]:
    """C sources with the constants of ``model``: ``{"ebs_model.h": ..., "ebs_model.c": ...}``.

    Parameters
    ----------
    model : NarxModel
        The surrogate model.
    identifier : str
        FMI ``modelIdentifier`` (a C identifier).
    guid : str
        FMI ``guid`` the binary checks in ``fmi2Instantiate``.

    Returns
    -------
    dict of str to str
        File name to C source text.
    """
    st = model.structure
    p = model.params
    d, n_rules = p.n_inputs, p.n_rules
    n_tot = sum(p.n_mfs)
    # The folding of canfis.Evaluator, with the same numpy expressions.
    inv_s = np.exp(-np.concatenate(p.log_widths))
    offset = -np.concatenate(p.centers) * inv_s
    mf_input = np.repeat(np.arange(d), p.n_mfs)
    grid = rule_grid(p.n_mfs)  # (d, R), C order: the last input fastest
    starts = np.concatenate([[0], np.cumsum(p.n_mfs)[:-1]])
    rule_mf = (grid + starts[:, None]).T  # (R, d): global MF index per rule and regressor
    xlo, xhi, ylo, yhi = model.guard_bounds()
    n_y = len(st.outputs)
    limit_lo, limit_hi = (model.output_limits if model.output_limits is not None
                          else (np.full(n_y, -np.inf), np.full(n_y, np.inf)))

    def slot(sig: str) -> tuple[int, int]:
        return (1, st.inputs.index(sig)) if sig in st.inputs else (0, st.outputs.index(sig))

    plan = [(*slot(t.signal), t.lag - 1) for t in st.terms]
    extra = [
        (i, *slot(sig), lag - 1, gain)
        for i, t in enumerate(st.terms)
        for sig, lag, gain in t.plus
    ]
    run_lo, run_hi = zip(*(model.runaway_bounds(name) for name in st.outputs), strict=True)
    # Guard step 2 (narx.FreeRun): the ARX predicts the fed-back outputs while a state term is
    # outside its bounds.
    has_arx = model.arx is not None
    arx = model.arx.consequents[0] if model.arx is not None else np.zeros((d + 1, len(st.outputs)))
    state_term = [int(all(sig in st.outputs for sig, _, _ in t.parts())) for t in st.terms]
    fed = {sig for t in st.terms for sig, _, _ in t.parts() if sig in st.outputs}
    fed_back = [int(name in fed) for name in st.outputs]
    dbl, integer = c_double, str

    header = f"""/* Generated by ebs-surrogate from the model `{_comment(model.name)}`: do not edit.
 * Constants of the CANFIS/NARX model read by ebs_freerun.c and ebs_fmi2.c. */
#ifndef EBS_MODEL_H
#define EBS_MODEL_H

#include <math.h>

#define EBS_MODEL_IDENTIFIER {c_string(identifier)}
#define EBS_GUID {c_string(guid)}
#define EBS_SAMPLE_TIME {dbl(model.sample_time)}
#define EBS_NU {len(st.inputs)}      /* exogenous inputs */
#define EBS_NY {len(st.outputs)}      /* outputs */
#define EBS_NX {d}      /* regressor terms */
#define EBS_NMF {n_tot}     /* membership functions, all regressors */
#define EBS_NR {n_rules}      /* rules */
#define EBS_LAG {st.max_lag}     /* largest lag */
#define EBS_NEXTRA {len(extra)}  /* extra parts of combined terms */
#define EBS_HAS_ARX {int(has_arx)}  /* the ARX baseline takes over the fed-back outputs */

{INTERNAL_NAMES}
{_internal_declarations()}
#endif
"""
    cons = p.consequents  # (R, d + 1, m)
    rows = []
    for r in range(n_rules):
        inner = ", ".join("{" + ", ".join(dbl(v) for v in cons[r, k]) + "}" for k in range(d + 1))
        rows.append("{" + inner + "}")
    rules = ",\n    ".join("{" + ", ".join(str(int(v)) for v in row) + "}" for row in rule_mf)
    names = [
        ("ebs_input_names", list(st.inputs)),
        ("ebs_output_names", list(st.outputs)),
        ("ebs_initial_names", [f"{n}_initial" for n in st.outputs]),
    ]
    source = [
        f"/* Generated by ebs-surrogate from the model file `{_comment(model.name)}`: "
        "do not edit. */\n",
        '#include "ebs_model.h"\n\n',
    ]
    for name, values in names:
        source.append(_array("char *const", name, values, c_string))
    source += [
        _array("double", "ebs_input_start", [model.input_start(n) for n in st.inputs], dbl),
        _array("double", "ebs_initial_outputs", model.initial_outputs.tolist(), dbl),
        _array("int", "ebs_mf_input", mf_input.tolist(), integer),
        _array("double", "ebs_inv_s", inv_s.tolist(), dbl),
        _array("double", "ebs_mf_offset", offset.tolist(), dbl),
        f"const int ebs_rule_mf[EBS_NR][EBS_NX] = {{\n    {rules}\n}};\n",
        "const double ebs_consequents[EBS_NR][EBS_NX + 1][EBS_NY] = {\n    "
        + ",\n    ".join(rows) + "\n};\n",
        _array("int", "ebs_plan_is_input", [a for a, _, _ in plan], integer),
        _array("int", "ebs_plan_column", [b for _, b, _ in plan], integer),
        _array("int", "ebs_plan_slot", [c for _, _, c in plan], integer),
        _array("int", "ebs_extra_count", [len(t.plus) for t in st.terms], integer),
        _array("int", "ebs_extra_term", [e[0] for e in extra], integer),
        _array("int", "ebs_extra_is_input", [e[1] for e in extra], integer),
        _array("int", "ebs_extra_column", [e[2] for e in extra], integer),
        _array("int", "ebs_extra_slot", [e[3] for e in extra], integer),
        _array("double", "ebs_extra_gain", [e[4] for e in extra], dbl),
        _array("double", "ebs_x_lower", model.lower.tolist(), dbl),
        _array("double", "ebs_x_upper", model.upper.tolist(), dbl),
        _array("double", "ebs_x_guard_lower", xlo.tolist(), dbl),
        _array("double", "ebs_x_guard_upper", xhi.tolist(), dbl),
        _array("double", "ebs_y_guard_lower", ylo.tolist(), dbl),
        _array("double", "ebs_y_guard_upper", yhi.tolist(), dbl),
        _array("double", "ebs_y_limit_lower", limit_lo.tolist(), dbl),
        _array("double", "ebs_y_limit_upper", limit_hi.tolist(), dbl),
        _array("double", "ebs_y_runaway_lower", list(run_lo), dbl),
        _array("double", "ebs_y_runaway_upper", list(run_hi), dbl),
        "const double ebs_arx[EBS_NX + 1][EBS_NY] = {\n    "
        + ",\n    ".join("{" + ", ".join(dbl(v) for v in row) + "}" for row in arx) + "\n};\n",
        _array("int", "ebs_state_term", state_term, integer),
        _array("int", "ebs_fed_back", fed_back, integer),
    ]
    return {"ebs_model.h": header, "ebs_model.c": "\n".join(source)}


def _comment(text: str) -> str:
    """``text`` safe inside a C block comment (ASCII, no comment terminator)."""
    return text.encode("ascii", "replace").decode("ascii").replace("*/", "* /")
