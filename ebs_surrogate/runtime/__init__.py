"""The model runtime that ships inside every pythonfmu surrogate FMU.

:mod:`.canfis` (evaluating a CANFIS model), :mod:`.structure` (regressor terms and structures),
:mod:`.model` (the model), :mod:`.document`, :mod:`.doc_fields` and :mod:`.params_dict` (the model
file document: its sections, single fields and CANFIS parameters) and :mod:`.narx` (the guarded
free run) import numpy and the standard library only, and each other by relative import, so that
an FMU can carry the files (``fmu.export.RUNTIME_MODULES``) as its own private package.  A test
imports them in a fresh interpreter with nothing but this folder on the path.  Training-only
maths (design matrices, Jacobians) lives in :mod:`ebs_surrogate.identification`.
"""
