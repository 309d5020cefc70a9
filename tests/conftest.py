"""Project-wide test fixtures and options.

* ``--hil-interface`` (default ``loopback``) and ``--hil-channel`` select the bus the contract
  suite (``-m contract``) runs on, e.g. ``--hil-interface socketcan --hil-channel vcan0``;
  they are the ``hdrive_hil`` pytest plugin's options (hdrive_hil/testing/plugin.py, entry
  point ``pytest11``), with ``--hil-mock`` and ``--hil-lockstep``.
* Every test is checked for leaks (autouse :func:`_no_leaks`): a
  :class:`~hdrive_hil.transport.base.Transport` or python-can bus opened during the test and not
  shut down, or a child process started during the test and still running at its end, fails the
  test (as an error in teardown) and is cleaned up.  Opt out with ``@pytest.mark.leaks_ok``.
* Tests marked ``vcan`` are skipped unless vcan0 exists and is up (run them inside
  ``tools/uml-vcan``).
* :func:`unique_channel` gives a fresh loopback bus name per test, :func:`open_bus` opens
  transports that are shut down after the test.
* SIGINT is delivered even when the run was started with it ignored (:func:`_deliver_sigint`).
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import logging
import multiprocessing
import os
import signal
import time
import uuid
import weakref
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from hdrive_hil.transport import base as transport_base
from hdrive_hil.transport import open_transport, resolve_interface

pytest_plugins = ("pytester",)  # for the leak checker's own tests

# -- tracking python-can buses ----------------------------------------------------------------
_BUSES: weakref.WeakSet[can.BusABC] = weakref.WeakSet()
_created = itertools.count()
_bus_creations = 0
_orig_bus_init = can.BusABC.__init__


def _tracking_bus_init(self: can.BusABC, *args: Any, **kwargs: Any) -> None:
    global _bus_creations
    _orig_bus_init(self, *args, **kwargs)
    _bus_creations += 1
    _BUSES.add(self)


class _UnclosedBusCounter(logging.Handler):
    """Counts python-can's "... was not properly shut down" warnings (a bus collected open)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.count = 0
        self.names: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if "was not properly shut down" in record.getMessage():
            self.count += 1
            self.names.append(record.getMessage())


_UNCLOSED = _UnclosedBusCounter()


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "leaks_ok: do not fail the test for buses or child processes left open"
    )
    can.BusABC.__init__ = _tracking_bus_init  # type: ignore[method-assign]
    logging.getLogger("can.bus").addHandler(_UNCLOSED)
    _deliver_sigint()


def _deliver_sigint() -> None:
    """SIGINT as a terminal delivers it, in this process and the children the tests start.

    A test run started in the background of a non-interactive shell (``bash .ci/run &``, a CI
    runner's job) inherits SIGINT ignored, exec keeps it ignored, and the tests that interrupt a
    child with SIGINT (a run, ``can.logger``) would then wait for a child that never hears it.
    A handled signal is reset to its default by exec, so handling it here is enough.  The
    product keeps an inherited ``SIG_IGN`` on purpose (``hdrive_hil.loop.interrupt``)."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_unconfigure(config: pytest.Config) -> None:
    can.BusABC.__init__ = _orig_bus_init  # type: ignore[method-assign]
    logging.getLogger("can.bus").removeHandler(_UNCLOSED)


def vcan0_up() -> bool:
    """True when a SocketCAN vcan0 exists and is up."""
    return resolve_interface("auto", None, use_python_can_config=False)[0] == "socketcan"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if vcan0_up():
        return
    skip = pytest.mark.skip(reason="vcan0 is not up (run inside user-mode-linux: tools/uml-vcan)")
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)


# -- child processes --------------------------------------------------------------------------
def _children() -> set[int]:
    """PIDs of this process's running (non-zombie) children, from /proc."""
    me = os.getpid()
    found: set[int] = set()
    task_dir = Path(f"/proc/{me}/task")
    try:
        for task in task_dir.iterdir():
            with contextlib.suppress(OSError):
                found.update(int(p) for p in (task / "children").read_text().split())
    except OSError:
        pass
    if not found and not Path(f"/proc/{me}/task/{me}/children").exists():
        for entry in Path("/proc").iterdir():  # no CONFIG_PROC_CHILDREN: scan
            if entry.name.isdigit():
                with contextlib.suppress(OSError, ValueError, IndexError):
                    stat = (entry / "stat").read_text()
                    fields = stat[stat.rindex(")") + 2 :].split()
                    if int(fields[1]) == me:
                        found.add(int(entry.name))
    running: set[int] = set()
    for pid in found:
        with contextlib.suppress(OSError, ValueError):
            stat = Path(f"/proc/{pid}/stat").read_text()
            if stat[stat.rindex(")") + 2 :].split()[0] != "Z":
                running.add(pid)
    return running


def _cmdline(pid: int) -> str:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return "?"
    return raw.replace(b"\0", b" ").decode(errors="replace").strip()[:120]


#: python-can's configuration from the environment (``auto`` consults it first).
PYTHON_CAN_ENV = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")


@pytest.fixture(autouse=True)
def _no_python_can_config(monkeypatch: pytest.MonkeyPatch) -> None:
    """No test sees this machine's python-can configuration (CAN_* variables, ``can.rc``,
    ``~/.canrc`` and friends): ``auto`` would pick the developer's adapter."""
    import can.util

    for name in PYTHON_CAN_ENV:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(can, "rc", {})
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])


@pytest.fixture(autouse=True)
def _no_leaks(request: pytest.FixtureRequest) -> Iterator[None]:
    """Fail a test that leaves a bus or a child process behind (see module docstring)."""
    buses_before = {id(b) for b in list(_BUSES) if not b._is_shutdown}
    transports_before = {id(t) for t in transport_base.live_transports()}
    children_before = _children()
    creations_before = _bus_creations
    unclosed_t_before = transport_base.unclosed_collected
    unclosed_b_before = _UNCLOSED.count
    yield
    if request.node.get_closest_marker("leaks_ok"):
        return
    problems: list[str] = []

    # Child processes: give exiting ones a moment, reap multiprocessing's.
    deadline = time.monotonic() + 1.0
    while True:
        multiprocessing.active_children()  # joins finished multiprocessing children
        new_children = _children() - children_before
        if not new_children or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    for pid in sorted(new_children):
        problems.append(f"child process {pid} still running: {_cmdline(pid)}")
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)  # started by this test
    if new_children:
        multiprocessing.active_children()

    if _bus_creations != creations_before:
        gc.collect()  # finalize buses dropped without shutdown while still in this test
    for transport in transport_base.live_transports():
        if id(transport) not in transports_before:
            problems.append(f"transport not shut down: {transport!r}")
            with contextlib.suppress(Exception):
                transport.shutdown()
    for bus in list(_BUSES):
        if not bus._is_shutdown and id(bus) not in buses_before:
            problems.append(f"python-can bus not shut down: {type(bus).__name__} {bus}")
            with contextlib.suppress(Exception):
                bus.shutdown()
    if transport_base.unclosed_collected != unclosed_t_before:
        count = transport_base.unclosed_collected - unclosed_t_before
        problems.append(f"{count} transport(s) garbage-collected without shutdown()")
    if _UNCLOSED.count != unclosed_b_before:
        problems.append(
            f"{_UNCLOSED.count - unclosed_b_before} python-can bus(es) garbage-collected "
            "without shutdown()"
        )
    if problems:
        pytest.fail("resource leak: " + "; ".join(problems), pytrace=False)


# -- buses -----------------------------------------------------------------------------------
@pytest.fixture
def unique_channel(request: pytest.FixtureRequest) -> str:
    """A loopback bus name no other test (or concurrent test run) uses."""
    return f"t{os.getpid()}-{next(_created)}-{uuid.uuid4().hex[:10]}"


@pytest.fixture
def hil_interface(request: pytest.FixtureRequest) -> str:
    """The interface chosen with ``--hil-interface``."""
    return str(request.config.getoption("--hil-interface"))


@pytest.fixture
def hil_channel(request: pytest.FixtureRequest, hil_interface: str, unique_channel: str) -> str:
    """The channel chosen with ``--hil-channel``; a fresh bus name for loopback/virtual."""
    channel = request.config.getoption("--hil-channel")
    if channel:
        return str(channel)
    if hil_interface in ("socketcan",):
        pytest.skip("--hil-interface socketcan needs --hil-channel (e.g. vcan0)")
    if hil_interface == "auto":
        backend, resolved = resolve_interface("auto", None, use_python_can_config=False)
        return resolved if backend == "socketcan" else unique_channel
    return unique_channel


@pytest.fixture
def open_bus(
    unique_channel: str,
) -> Iterator[Callable[..., transport_base.Transport]]:
    """Factory ``open_bus(interface="loopback", channel=unique_channel, **kw)`` -> Transport.

    Every transport it opens is shut down after the test.
    """
    opened: list[transport_base.Transport] = []

    def factory(
        interface: str = "loopback", channel: str | None = None, **kwargs: Any
    ) -> transport_base.Transport:
        transport = open_transport(interface, channel or unique_channel, **kwargs)
        opened.append(transport)
        return transport

    yield factory
    for transport in reversed(opened):
        transport.shutdown()
