"""Why a fit stopped: the status codes and messages of both Levenberg-Marquardt fits, in one table.

``FitResult.status`` of the one-step fit (:func:`.training.fit_canfis`) is the key of
:data:`STOP_MESSAGES`; the output-error fit (:mod:`.simfocus`) reports its reason with the keys of
:data:`SIM_STOP_MESSAGES` in ``FitResult.sim_message``.  Messages are format strings filled with
the fit's options.
"""

from __future__ import annotations

from typing import Any

__all__ = ["STOP_MESSAGES", "SIM_STOP_MESSAGES", "stop_message", "sim_stop_message"]

#: Status of the one-step fit -> message (MINPACK-like codes; 1-4 count as success).
STOP_MESSAGES: dict[int, str] = {
    0: "reached max_iter={max_iter} without meeting tol or gtol",
    1: "gradient test below gtol={gtol:g}",
    2: "relative cost reduction below tol={tol:g}",
    3: "mu blew up: no step reduces the cost (a minimum to working precision)",
    4: "the residual is exactly zero",
}

#: Reason the output-error fit stopped -> message.
SIM_STOP_MESSAGES: dict[str, str] = {
    "max_iter": "reached max_iter={max_iter}",
    "mu": "mu blew up: no step lowers the free-run cost (a local minimum)",
    "tol": "relative free-run cost reduction below tol={tol:g}",
}


def stop_message(status: int, **options: Any) -> str:
    """The message of one-step fit status ``status``, filled with the fit's ``options``."""
    return STOP_MESSAGES[status].format(**options)


def sim_stop_message(reason: str, **options: Any) -> str:
    """The message of output-error stop ``reason`` (a key of :data:`SIM_STOP_MESSAGES`)."""
    return SIM_STOP_MESSAGES[reason].format(**options)
