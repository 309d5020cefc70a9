"""The autouse leak check of tests/conftest.py fails tests that leak buses or processes."""

from __future__ import annotations

from pathlib import Path

import pytest

CONFTEST = Path(__file__).resolve().parents[1] / "conftest.py"

INNER = """
import subprocess, sys, multiprocessing, time
import can
import pytest
from hdrive_hil.transport import open_transport

def test_clean(unique_channel):
    with open_transport("loopback", unique_channel):
        pass
    subprocess.run([sys.executable, "-c", "pass"], check=True)

def test_leaks_transport(unique_channel):
    globals().setdefault("kept", []).append(open_transport("virtual", unique_channel))

def test_drops_transport(unique_channel):
    open_transport("loopback", unique_channel)  # dropped, collected without shutdown

def test_leaks_raw_bus(unique_channel):
    globals()["bus"] = can.Bus(interface="virtual", channel=unique_channel)

def test_leaks_child():
    globals()["p"] = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])

def _sleep():
    time.sleep(60)

def test_leaks_mp_child():
    p = multiprocessing.get_context("fork").Process(target=_sleep)
    p.start()
    globals()["mp"] = p

@pytest.mark.leaks_ok
def test_opted_out(unique_channel):
    globals()["ok"] = open_transport("virtual", unique_channel)
    globals()["ok"].shutdown()
"""


def test_leak_checker(pytester: pytest.Pytester) -> None:
    pytester.makeconftest(CONFTEST.read_text())
    pytester.makepyfile(test_inner=INNER)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-q")
    result.assert_outcomes(passed=7, errors=5)
    out = result.stdout.str()
    assert "transport not shut down: <VirtualTransport virtual:" in out
    assert "transport(s) garbage-collected without shutdown()" in out
    assert "python-can bus not shut down: VirtualBus" in out
    assert "child process" in out and "still running" in out
    for name in ("leaks_transport", "drops_transport", "leaks_raw_bus", "leaks_child"):
        assert f"ERROR test_inner.py::test_{name}" in out
    assert "ERROR test_inner.py::test_leaks_mp_child" in out
