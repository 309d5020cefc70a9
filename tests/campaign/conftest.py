"""Fixtures of the campaign tests."""

from __future__ import annotations

import multiprocessing.resource_tracker

import pytest


@pytest.fixture(scope="module", autouse=True)
def _resource_tracker() -> None:
    """Start multiprocessing's resource tracker before the first test of a module.

    Dask's local cluster starts its worker processes with the ``spawn`` method, which starts
    this one helper process on first use; it serves the whole pytest process and ends with
    it, so it is not a process a campaign leaves behind.  Started here, outside any test, the
    leak checker (``tests/conftest.py``) sees it as already running and still catches every
    worker or nanny process that a campaign fails to stop.
    """
    multiprocessing.resource_tracker.ensure_running()
