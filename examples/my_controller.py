"""A controller written in Python, for ``--controller my_controller:make``.

Run from this directory (the current directory is searched), or put the module on PYTHONPATH.
"""

from ebs_surrogate.closedloop.control_design import design_pi
from ebs_surrogate.closedloop.controllers import BoostController


class SlowerNominal:
    """The nominal design at a lower crossover, wrapped in the three things the harness needs."""

    sample_time = 0.001  # s

    def __init__(self) -> None:
        self._inner = BoostController(design_pi(crossover=25.0), sample_time=self.sample_time)

    def reset(self) -> None:
        self._inner.reset()

    def update(self, reference: float, measured: float) -> float:
        """Pressure demand and measured pressure in bar -> plunger command in mm."""
        return self._inner.update(reference, measured)


def make() -> SlowerNominal:
    return SlowerNominal()
