"""FMI 2.0 co-simulation: export, the slaves that ship, hosting, checks and conformance.

* :mod:`.export` — :func:`~.export.export_model_fmu` / :func:`~.export.export_physics_fmu`
  (pythonfmu runtime; :data:`~.export.RUNTIME_MODULES` lists the package modules it ships);
* :mod:`.native_export`, :mod:`.native_codegen`, :mod:`.native_build`, ``native/`` — the native
  (C99) runtime: generated model tables, the C sources and the cross-compiler driver;
* :mod:`.common` — what both runtimes share (output path checks, identifiers, validate-and-move);
* ``slaves/`` — the pythonfmu slave scripts copied into an FMU (data, not imported here);
* :mod:`.host` — one FMU host (fmpy) used by the closed loop;
* :mod:`.check` — fmpy validation and FMU-versus-model comparison;
* :mod:`.conformance` — the randomized FMI conformance suite (``ebs-surrogate conformance``).
"""
