"""The demo report read as the brake engineer it is for: its verdict line, its words on how the
actuator model was trained and what it says about a bad model, on small summaries and records
(the whole demo runs in ``test_demo.py``)."""

from __future__ import annotations

from typing import Any

import pytest

from ebs_surrogate.reporting import report


def _actuator_summary(sim_message: str) -> dict[str, Any]:
    return {"actuator": {"terms": ["actuator_volume(k-1)"], "n_mfs": [2], "n_rules": 2,
                         "n_iter": 15, "focus": "simulation", "sim_n_iter": 5,
                         "sim_message": sim_message, "shrinkage": 1e-8, "fit": {},
                         "figures": {}}}


@pytest.mark.parametrize(("message", "budget"), [
    ("relative free-run cost reduction below tol=0.0001", False),
    ("mu blew up: no step lowers the free-run cost (a local minimum)", False),
    ("reached max_iter=5", True),
])
def test_the_output_error_fit_is_said_to_have_used_its_budget_only_when_it_did(message, budget):
    # The seed-0 demo printed "(relative free-run cost reduction below tol=0.0001: the
    # iteration budget, not convergence)": a fit that met its tolerance called unconverged.
    text = "\n".join(report._actuator_section(_actuator_summary(message)))
    assert f"({message}" in text
    assert ("the iteration budget, not convergence" in text) == budget
