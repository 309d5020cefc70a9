"""Identification on the machine: the back-EMF motor constant (``kemf``) and the lumped mass
per axis from a frequency response measured while jogging (``jog``).

Import from the submodules; this package imports nothing at import time.
"""
