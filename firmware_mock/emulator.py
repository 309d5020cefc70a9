"""The bus loop: when plant time advances, in real time or in lockstep, and the mock's entry.

The parts: :mod:`~firmware_mock.firmware` (drives, plant, tick), :mod:`~firmware_mock.receive`
(the host's frames, watchdog), :mod:`~firmware_mock.reports` (frame contents),
:mod:`~firmware_mock.sender` (the way out, faults on send), :mod:`~firmware_mock.stats`
(summary, falling-behind report).  This module decides when each runs.

* **Real time** (default): plant time follows the wall clock.  The loop sleeps in the bus's
  receive until the next tick is due; whenever it wakes it reads everything pending
  (``Transport.recv_pending``), catches the plant up to the wall clock (with the currents that
  were in force), then acts on the frames (the newest setpoint only; the older ones are
  superseded).  Everything one pass makes leaves as one burst, the encoder answers first, then
  the other frames in the order they were made, so alive counters rise by one on the bus.  If
  the process is starved for more than ``max_catch_up_s`` the plant skips the excess (an
  overrun; the cycles skipped are counted) instead of racing.  While setpoints arrive every
  cycle the loop does not wake up for ticks: the next setpoint's catch-up runs the tick that
  fell due.  A wake-up costs more CPU on a VM than a cycle's work.
* **Spin** (real time, ``spin_s > 0``, ``--rt``): waking a sleeping process on a VM costs more
  than a drive's whole answer time (docs/mock.md, "Timing": the idle vCPU halts; the sender
  pays an IPI).  While setpoints flow, the loop therefore sleeps only until ``spin_s`` before the
  next one is expected (the last one's arrival plus the host's period, the median of the last
  intervals) and then polls the bus without blocking until it comes or ``spin_s`` after it was
  expected, keeping the plant caught up to the wall clock meanwhile (the ticks that fall due
  run while polling, their frames held for the answer's burst).  When the setpoint arrives only
  the last plant step or two remain before its answer.  A setpoint that comes later than that
  is met the ordinary way (sleeping in the receive).  The frames and their order are those of
  the ordinary real-time loop; only the waiting differs.
* **Lockstep**: plant time advances only by valid setpoints, exactly one cycle each.  A
  setpoint is answered with the encoder state at its instant, then its currents act for one
  cycle and the tick at the end of that cycle runs.  Frames therefore depend on nothing but the
  sequence of setpoints, the parameters and the seed: two runs give identical frames.

Heartbeats: one BOOTUP heartbeat per drive at start; then every ``heartbeat_s`` of plant time.
In lockstep, while no setpoint has arrived for a heartbeat period of wall time, heartbeats are
also sent on the wall clock, so a host can discover an idle mock; these are the only frames of
a lockstep run that depend on the wall clock (with the watchdog's, whose lockstep time,
``lockstep_watchdog_s``, is long enough that only a host that is gone trips it).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from firmware_mock.bemf import BemfConfig
from firmware_mock.config import BusTiming, MockConfig, bus_timing
from firmware_mock.faults import FaultInjector, parse_faults
from firmware_mock.firmware import Firmware
from firmware_mock.plant import Machine, build_machine
from firmware_mock.receive import Receiver
from firmware_mock.reports import Reports
from firmware_mock.sender import FrameSender
from firmware_mock.stats import EmulatorStats, LagMonitor
from firmware_mock.sync_pll import SyncPll
from hdrive_hil.errors import HdriveError, TransportError
from hdrive_hil.protocol.enums import FaultCode

if TYPE_CHECKING:
    from hdrive_hil.protocol import Protocol
    from hdrive_hil.transport import Transport

__all__ = ["Emulator", "EmulatorStats", "StopFlag", "config_machine", "emulated_bus", "run_mock"]

#: Most frames read in one pass (the rest wait for the next pass).
_DRAIN_LIMIT = 512
#: Setpoint intervals the host's period is estimated from (median).
_PERIOD_WINDOW = 8


class StopFlag:
    """Set from a signal handler or another thread; the loop checks it at least every
    ``poll_s``."""

    __slots__ = ("reason", "stopped")

    def __init__(self) -> None:
        self.stopped = False
        self.reason = ""

    def set(self, reason: str = "stop") -> None:
        """Ask the loop to stop."""
        self.reason = reason
        self.stopped = True


def config_machine(config: MockConfig) -> Machine:
    """The plant ``config`` asks for: its file, perturbed by its options, at rest at home."""
    return build_machine(
        config.plant_params,
        config.perturb,
        config.seed,
        config.plant_dt_s,
        friction_law=config.perturb_friction_law,
    )


def _fault_codes() -> dict[str, int]:
    return {c.name: int(c) for c in FaultCode}


class Emulator:
    """Three drives and the plant on one bus.

    Parameters
    ----------
    config : MockConfig
        Options.
    proto : Protocol
        The loaded DBC.
    transport : Transport
        The open bus (the caller owns it and shuts it down).
    clock : callable
        Monotonic wall clock in seconds (tests may pass their own).
    machine : Machine, optional
        The plant (default: built from ``config``).
    bemf_config : BemfConfig, optional
        Hand and ADC parameters.
    """

    def __init__(
        self,
        config: MockConfig,
        proto: Protocol,
        transport: Transport,
        *,
        clock: Callable[[], float] = time.monotonic,
        machine: Machine | None = None,
        bemf_config: BemfConfig | None = None,
    ) -> None:
        self.config = config
        self.transport = transport
        self.clock = clock
        self.timing: BusTiming = bus_timing(proto)
        machine = machine or config_machine(config)
        self.stats = EmulatorStats()
        self.lag = LagMonitor(self.stats)
        self.faults = FaultInjector(parse_faults(config.faults, _fault_codes()), config.seed)
        self.max_catch_up_s = 0.1
        self.sender = FrameSender(
            transport, self.faults, self.stats, clock, self._plant_time, config.fd
        )
        self.reports = Reports(proto, self.sender, config.dc_bus_v, config.temperature_degc)
        self.firmware = Firmware(
            config,
            machine,
            self.timing,
            self.reports,
            self.sender,
            self.faults,
            self.stats,
            transport,
            bemf_config or BemfConfig(),
        )
        self.plant = self.firmware.plant
        self.drives = self.firmware.drives
        self.receiver = Receiver(config, proto, self.firmware, self.reports, self.stats, self.lag)
        #: Real time: the drives' sampling instants, locked to the setpoints' arrivals.
        self.sync = SyncPll(self.timing.cycle_s)
        if not config.lockstep:
            self.receiver.latch = self._latch_at
        self._t0_wall = 0.0
        self._last_hb_wall = -math.inf
        #: Real time: poll this long before (and after) the next setpoint is expected (0: never).
        self.spin_s = 0.0
        self._intervals: list[float] = []
        self._last_arrival: float | None = None
        self._period_s = self.timing.cycle_s

    def _latch_at(self, t_s: float) -> None:
        """Latch the drives' encoders for the SYNC that arrived at monotonic time ``t_s``: at
        the drives' SYNC-locked instant (:class:`~firmware_mock.sync_pll.SyncPll`) plus the
        PLL's residual jitter (the plant's present state is at ``t0 + steps_done dt`` on the
        same clock)."""
        fw = self.firmware
        t_sample = self.sync.update(t_s) + fw.sync_offset_s()
        fw.latch_encoders(t_sample - (self._t0_wall + fw.steps_done * fw.plant.dt_s))

    def _plant_time(self) -> float:
        return self.firmware.t_s()

    def start(self) -> None:
        """Boot the drives and announce them (BOOTUP heartbeat, first Status)."""
        self._t0_wall = self.clock()
        self.firmware.boot()
        self._last_hb_wall = self.clock()

    def _catch_up(self, now: float) -> None:
        fw = self.firmware
        dt = fw.plant.dt_s
        behind = math.floor((now - self._t0_wall) / dt + 1e-9) - fw.steps_done
        if behind <= 0:
            return
        limit = round(self.max_catch_up_s / dt)
        if behind > limit:  # starved: skip the excess rather than race to catch up
            self.stats.overruns += 1
            self.stats.skipped_cycles += (behind - limit) // fw.steps_per_cycle
            self._t0_wall += (behind - limit) * dt
            behind = limit
        fw.advance(behind)

    def _read(self, timeout_s: float) -> list[Any]:
        """The frames one pass acts on: wait up to ``timeout_s`` for one, then (real time)
        everything else already pending."""
        transport = self.transport
        try:
            msg = transport.recv(timeout_s)
            if msg is None:
                return []
            if self.config.lockstep:
                return [msg]
            return [msg, *transport.recv_pending(_DRAIN_LIMIT)]
        except TransportError as err:
            self.stats.recv_errors += 1
            if self.stats.recv_errors == 1:
                print(f"firmware_mock: receive failed: {err}", file=sys.stderr)
            time.sleep(0.001)
            return []

    def _note_arrival(self) -> None:
        """Track the host's setpoint period (median of the last intervals) for the spin."""
        last = self.receiver.last_setpoint
        if last is None or last == self._last_arrival:
            return
        if self._last_arrival is not None:
            gap = last - self._last_arrival
            if 0.0 < gap < 0.1:
                window = self._intervals
                window.append(gap)
                if len(window) > _PERIOD_WINDOW:
                    del window[0]
                self._period_s = sorted(window)[len(window) // 2]
        self._last_arrival = last

    def _expected(self, now: float) -> float | None:
        """When the next setpoint is expected, while they flow and spinning is on; else None."""
        last = self.receiver.last_setpoint
        if self.spin_s <= 0.0 or last is None or now - last > 2.0 * self._period_s:
            return None
        return last + self._period_s

    def _spin(self, until: float) -> list[Any]:
        """Poll the bus without blocking until a frame is pending or ``until``, keeping the
        plant caught up meanwhile (call with the sender held)."""
        transport, clock = self.transport, self.clock
        try:
            while True:
                msgs = transport.recv_pending(_DRAIN_LIMIT)
                if msgs:
                    return msgs
                now = clock()
                if now >= until:
                    return []
                self._catch_up(now)
        except TransportError:
            return self._read(0.0)  # counts and reports it

    def _watchdog_due(self, now: float) -> bool:
        deadline = self.receiver.watchdog_deadline()
        return deadline is not None and now >= deadline

    def _last_look(self) -> None:
        """Real time, before the watchdog trips: act on the frames already pending.  A
        setpoint that arrived while this process was not running (a scheduling stall between
        its last look and the watchdog check) came in time; a drive's watchdog is reset by
        the reception itself."""
        msgs = self._read(0.0)
        if msgs:
            now = self.clock()
            self.sender.hold()
            self._catch_up(now)
            self.receiver.on_frames(msgs, now)
            self._note_arrival()
            self.sender.release()

    def _wake_time(self, now: float, poll_s: float, end: float) -> float:
        """When the loop must look again: the next tick (real time), the watchdog deadline,
        the next delayed frame, ``poll_s`` from now, the end."""
        fw = self.firmware
        cycle_s = self.timing.cycle_s
        if not self.config.lockstep:
            wake = self._t0_wall + (fw.steps_done + fw.steps_to_tick) * fw.plant.dt_s
            last = self.receiver.last_setpoint
            if last is not None and now - last < 2.0 * cycle_s:
                # setpoints are flowing: the next one's catch-up runs the due tick, so do not
                # wake for it (a wake-up costs more CPU here than a cycle's work)
                wake += cycle_s
        else:
            wake = now + poll_s
        deadline = self.receiver.watchdog_deadline()
        if deadline is not None and deadline < wake:
            wake = deadline
        delayed = self.sender.next_delayed()
        if delayed is not None and delayed < wake:
            wake = delayed
        return min(wake, now + poll_s, end)

    def _idle_heartbeats(self, now: float) -> None:
        """Lockstep: heartbeats on the wall clock while no setpoint comes."""
        hb_s = self.timing.heartbeat_s
        last = self.receiver.last_setpoint
        if (last is None or now - last >= hb_s) and now - self._last_hb_wall >= hb_s:
            self.reports.heartbeats(self.firmware.node_state)
            self._last_hb_wall = now

    def run(self, stop: StopFlag, poll_s: float = 0.02) -> EmulatorStats:
        """Serve the bus until ``stop`` is set or ``config.duration_s`` has passed.

        Parameters
        ----------
        stop : StopFlag
            Set by the signal handlers.
        poll_s : float
            Longest time the loop blocks before looking at ``stop`` again.

        Returns
        -------
        EmulatorStats
        """
        clock = self.clock
        lockstep = self.config.lockstep
        sender = self.sender
        receiver = self.receiver
        self.start()
        end = math.inf if self.config.duration_s is None else self._t0_wall + self.config.duration_s
        while not stop.stopped:
            now = clock()
            if now >= end:
                stop.set("duration")
                break
            if lockstep:
                self._idle_heartbeats(now)
            else:
                sender.hold()
                self._catch_up(now)
                sender.release()
            wake = self._wake_time(now, poll_s, end)
            expected = None if lockstep else self._expected(now)
            if expected is not None and now >= expected - self.spin_s:
                # spin (module docstring): the ticks that fall due while polling join the
                # burst of the answer, after it, as they would when run by its catch-up
                sender.hold()
                msgs = self._spin(min(expected + self.spin_s, wake))
            else:
                if expected is not None:
                    wake = min(wake, expected - self.spin_s)
                msgs = self._read(max(0.0, wake - now))
                if msgs:
                    sender.hold()
            now = clock()
            if msgs:
                # everything the frames cause goes out as one burst: the encoder answers
                # first, then the ticks run while catching up and the Status of any change,
                # in the order they were made
                if not lockstep:
                    self._catch_up(now)
                receiver.on_frames(msgs, now)
                if not lockstep:
                    self._note_arrival()
            sender.release()
            if sender.next_delayed() is not None:
                sender.flush_delayed(now)
            if not lockstep and not msgs and self._watchdog_due(now):
                self._last_look()
            receiver.check_watchdog(now)
            if not lockstep:
                self.lag.check(now)
        self._finish()
        return self.stats

    def _finish(self) -> None:
        stats = self.stats
        rx = self.receiver.rx.stats
        stats.e2e_rejected = dict(rx.e2e_rejected)
        stats.unknown_id = rx.unknown_id
        stats.malformed = rx.malformed
        stats.kernel_drops = self.transport.stats.rx_dropped
        stats.faults.update({k: v for k, v in self.faults.counts.items() if v})
        self.sender.finish()


def _prepare_process(rt_priority: int, cpu: int | None) -> None:
    """SCHED_FIFO, locked memory and CPU affinity as asked; one stderr line per refusal."""
    if rt_priority <= 0 and cpu is None:
        return
    import warnings

    from hdrive_hil.loop.realtime import prepare_realtime

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        prepare_realtime(
            priority=rt_priority, cpu=cpu, lock_memory=rt_priority > 0, freeze_gc=False
        )
    for warning in caught:
        print(f"firmware_mock: warning: {warning.message}", file=sys.stderr)


def emulated_bus(interface: str, channel: str | None) -> tuple[str, str]:
    """The emulated bus the mock serves: ``(backend, channel)``.

    ``auto`` is vcan0 or the loopback emulation (python-can's configuration, which may name a
    bench's adapter, is not consulted).  The mock impersonates the three drives, so a bus that
    may reach real ones is refused: a python-can hardware adapter, a SocketCAN device that is
    not vcan (or whose kind cannot be read).

    Raises
    ------
    HdriveError
        A hardware bus, or an unknown interface (one line).
    """
    from hdrive_hil.transport import resolve_interface
    from hdrive_hil.transport.emulated import is_emulated_bus

    emulated, what = is_emulated_bus(interface, channel, use_python_can_config=False)
    if not emulated:
        raise HdriveError(
            f"the mock refuses a hardware bus: {what} may reach real drives (use loopback, "
            "virtual or a vcan device)"
        )
    return resolve_interface(interface, channel, use_python_can_config=False)


def run_mock(
    config: MockConfig,
    stop: StopFlag | None = None,
    *,
    quiet: bool = False,
    rt_priority: int = 0,
    cpu: int | None = None,
    spin_s: float = 0.0,
) -> int:
    """Run the mock until SIGINT/SIGTERM, ``stop`` or ``config.duration_s``; the CLI's body.

    Everything that can be wrong with the options (parameter file, fault spec, DBC, the
    ``--report`` folder) is checked before the bus is opened.  With ``config.report_path`` the
    JSON report (:mod:`firmware_mock.exit_report`) is written when the loop has ended, on
    every normal way out (``--duration``, SIGINT, SIGTERM, ``stop``).  The bus is shut down
    (idempotently, frame log flushed) on every way out.

    Parameters
    ----------
    config : MockConfig
    stop : StopFlag, optional
        Stop flag (default: a new one, set by SIGINT and SIGTERM).
    quiet : bool
        Do not print the one-line summary to stderr at exit.
    rt_priority : int
        SCHED_FIFO priority of the process (0: stay on SCHED_OTHER); with locked memory.
    cpu : int, optional
        CPU to pin the process to.
    spin_s : float
        Real time: poll for the next setpoint from this long before it is expected (see the
        module docstring; 0: always sleep in the receive).

    Each scheduling request that is refused is one warning line on stderr, and the mock runs
    on without it.

    Returns
    -------
    int
        Exit status (0).

    Raises
    ------
    HdriveError
        Bad options, parameters, fault spec or bus; a report that cannot be written.
    """
    import gc
    import signal
    import threading

    from hdrive_hil.protocol import load_protocol
    from hdrive_hil.transport import open_transport
    from hdrive_hil.transport.socketcan import exact_id_filters

    backend, channel = emulated_bus(config.interface, config.channel)
    proto = load_protocol()  # also checks the enums against the DBC
    bus_timing(proto)
    parse_faults(config.faults, _fault_codes())
    machine = config_machine(config)
    stop = stop or StopFlag()
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            name = signal.Signals(signum).name

            def handler(_signum: int, _frame: Any, name: str = name) -> None:
                stop.set(name)

            previous[signum] = signal.signal(signum, handler)
    try:
        accept: dict[str, Any] = {}
        if backend == "socketcan":
            # acceptance filters, as a drive's CAN controller has (in the kernel): a flood of
            # other identifiers does not reach the firmware (nor its unknown-ID count)
            accept["can_filters"] = exact_id_filters(
                m.frame_id for m in proto.db.messages if "HOST" in (m.senders or ())
            )
        with open_transport(
            backend, channel, fd=config.fd, log_path=config.log_path, **accept
        ) as transport:
            emulator = Emulator(config, proto, transport, machine=machine)
            emulator.spin_s = spin_s
            _prepare_process(rt_priority, cpu)
            gc.collect()
            gc.freeze()  # the start-up objects never need scanning again
            stats = emulator.run(stop)
    finally:
        for number, old in previous.items():
            signal.signal(number, old)
    if config.report_path is not None:
        from firmware_mock.exit_report import build_report, write_report

        try:
            write_report(config.report_path, build_report(emulator, proto, stop.reason))
        except OSError as err:
            raise HdriveError(
                f"--report: cannot write {config.report_path}: {err.strerror or err}"
            ) from err
    if not quiet:
        mode = "lockstep" if config.lockstep else "real time"
        print(
            f"firmware_mock: stopped ({stop.reason or 'done'}), {mode}: {stats.summary()}",
            file=sys.stderr,
        )
    return 0
