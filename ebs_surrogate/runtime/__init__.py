"""The model runtime that ships inside every pythonfmu surrogate FMU.

:mod:`.canfis` (evaluating a CANFIS model), :mod:`.structure` (regressor terms and structures),
:mod:`.model` (the model file document) and :mod:`.narx` (the guarded free run) import numpy and
the standard library only, and each other by relative import, so that an FMU can carry the four
files as its own private package.  A test
imports them in a fresh interpreter with nothing but this folder on the path.  Training-only
maths (design matrices, Jacobians) lives in :mod:`ebs_surrogate.identification`.
"""
