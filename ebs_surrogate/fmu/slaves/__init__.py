"""pythonfmu slave scripts; each file is copied into an FMU's ``resources/`` by :mod:`..export`.

The scripts live inside the package (not in the top-level ``fmu/`` folder) so that a non-editable
install still carries them.  They are data for the FMU builder and are not imported by the package.
"""
