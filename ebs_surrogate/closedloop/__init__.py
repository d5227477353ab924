"""The closed-loop harness: controllers, plants, scenarios, metrics, baselines, jobs.

* :mod:`.controllers`, :mod:`.controller_file`, :mod:`.controller_io` — the boost controllers
  (python-control), controller files and controller FMUs;
* :mod:`.scenario_model`, :mod:`.scenarios` — what a scenario is, and TOML scenario files (built-in
  ones in ``builtin_scenarios/``) with :mod:`.scenario_reference` (their ``[reference]`` table
  and its demand) and :mod:`.scenario_values` (their typed TOML values);
* :mod:`.plant_io` — the plant of a run (surrogate model, model FMU or physics FMU);
* :mod:`.harness` — the fixed-step loop;
* :mod:`.metrics` — step and tracking metrics of a response;
* :mod:`.baselines` — regression baselines (package data in ``builtin_baselines/``);
* :mod:`.runresult`, :mod:`.job` — one closed-loop run and the ``closed-loop`` job;
* :mod:`.suite`, :mod:`.junit` — the ``test`` job and its JUnit report;
* :mod:`.fidelity`, :mod:`.fidelity_job` — surrogate-versus-physics fidelity and its job.
"""
