"""The model runtime that ships inside every pythonfmu surrogate FMU.

:mod:`.canfis` (evaluating a CANFIS model) and :mod:`.narx` (model structure, model file
document, the guarded free run) import numpy and the standard library only, and each other by
relative import, so that an FMU can carry the two files as its own private package.  A test
imports them in a fresh interpreter with nothing but this folder on the path.  Training-only
maths (design matrices, Jacobians) lives in :mod:`ebs_surrogate.identification`.
"""
