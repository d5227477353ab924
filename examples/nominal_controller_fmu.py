"""The nominal boost controller as an FMI 2.0 co-simulation FMU (pythonfmu).

Build it with::

    pythonfmu build -f examples/nominal_controller_fmu.py

and test it with ``ebs-surrogate test --controller NominalControllerFmu.fmu ...``.  Inputs
``pressure_demand`` and ``actuator_pressure`` (bar), output ``plunger_cmd`` (mm), sample time
1 ms.  At every ``doStep(t_k, Ts)`` the controller computes the command for ``[t_k, t_k + Ts)``
from the inputs set at ``t_k``.  The FMU imports ``ebs_surrogate``, which must be installed in
the Python that runs it.
"""

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real

from ebs_surrogate.closedloop.controllers import nominal_controller

SAMPLE_TIME = 0.001


class NominalControllerFmu(Fmi2Slave):
    """Boost controller: PI + pressure-volume feed-forward, 1 ms."""

    author = "ebs-surrogate example"
    description = "The nominal boost controller of ebs-surrogate as an FMU"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=SAMPLE_TIME)
        self.pressure_demand = 0.0
        self.actuator_pressure = 0.0
        self.plunger_cmd = 0.0
        self.register_variable(Real("pressure_demand", causality=Fmi2Causality.input))
        self.register_variable(Real("actuator_pressure", causality=Fmi2Causality.input))
        self.register_variable(Real("plunger_cmd", causality=Fmi2Causality.output))
        self.controller = nominal_controller(SAMPLE_TIME)

    def exit_initialization_mode(self):
        self.controller.reset()

    def do_step(self, current_time, step_size):
        self.plunger_cmd = self.controller.update(self.pressure_demand, self.actuator_pressure)
        return True
