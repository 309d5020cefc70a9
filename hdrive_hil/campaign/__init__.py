"""Campaigns: Monte-Carlo robustness sweeps of ``simulate`` runs on Dask.

Import from the submodules; this package imports nothing (and no Dask) at import time.
"""
