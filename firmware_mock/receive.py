"""The host's frames: E2E check, setpoints, EStop, and the setpoint watchdog.

Every frame from the host passes the protocol's :class:`~hdrive_hil.protocol.protocol.FrameReceiver`
(E2E check, unknown and malformed frames counted); a rejected frame is never acted upon and
does not feed the watchdog.

**Setpoints.**  A valid setpoint is answered at once with the three encoder frames (its
``Counter`` echoed, the encoder state at that instant, as a drive answering SYNC does), its
``Control`` walks the state machines (a Status of every drive whose state changed goes out
right after) and its currents act from the next plant step.  In real time the loop hands over
everything that was pending in one pass (:meth:`Receiver.on_frames`): every frame is checked in
order, every EStop acted upon, but only the newest valid setpoint is acted upon; the older ones
are *superseded* (a drive that reads its mailbox late acts on the latest command, not on a
backlog); a superseded setpoint younger than the watchdog time is still answered with the
encoders at that instant, so a host loses no answer to one late pass.

**Watchdog** (wall clock in both modes).  An armed drive (OPERATION_ENABLED,
QUICK_STOP_ACTIVE) that has not seen a valid setpoint for the watchdog time loses the
connection: COMM_TIMEOUT, with the reaction of its abort connection option code
(:meth:`~firmware_mock.drive.Drive.lose_connection`: a quick stop, then FAULT; or FAULT at
once).  In lockstep plant time stands still without setpoints, so there the firmware runs the
plant on by itself until the reaction has ended (:meth:`~firmware_mock.firmware.Firmware.
run_out`): the stop happens in plant time, as fast as the machine computes it, and the same
way in every run.  The time is the mode's (:attr:`~firmware_mock.config.MockConfig.
active_watchdog_s`): ``watchdog_s`` in real time, the much longer ``lockstep_watchdog_s`` in
lockstep, where a slow host only slows the run and the watchdog is there for a host that is
gone.

In real time the watchdog counts from each setpoint's receive timestamp (when the kernel or
the emulated bus took it in), not from when the loop read it.  A setpoint that waited longer
than ``watchdog_s`` before being read is *stale*: it is still acted upon, but it does not feed
the watchdog, so a host that stopped is noticed however far behind the mock has fallen.

In lockstep the watchdog counts from when the setpoint was read, however long it waited: the
host sends the next setpoint only after the answers to this one, so while it waited unread the
host was waiting for the mock, and a mock that was not running must not blame the host for it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import can

from hdrive_hil.protocol.enums import FaultCode

if TYPE_CHECKING:
    from firmware_mock.config import MockConfig
    from firmware_mock.firmware import Firmware
    from firmware_mock.reports import Reports
    from firmware_mock.stats import EmulatorStats, LagMonitor
    from hdrive_hil.protocol import Protocol

__all__ = ["Receiver"]


class Receiver:
    """Acts on the host's frames (see the module docstring).

    Parameters
    ----------
    config : MockConfig
    proto : Protocol
    firmware : Firmware
    reports : Reports
    stats : EmulatorStats
    lag : LagMonitor
        Where the queueing delay of each pass is recorded.
    wall_time : callable
        The clock of the frames' receive timestamps (``time.time``).
    """

    def __init__(
        self,
        config: MockConfig,
        proto: Protocol,
        firmware: Firmware,
        reports: Reports,
        stats: EmulatorStats,
        lag: LagMonitor,
        wall_time: Callable[[], float] = time.time,
    ) -> None:
        self.config = config
        self.firmware = firmware
        self.reports = reports
        self.stats = stats
        self.lag = lag
        self.wall_time = wall_time
        self.rx = proto.receiver(["EStop", "Setpoint", "Heartbeat_HOST"])
        self._setpoint_id = proto.codec("Setpoint").frame_id
        self._estop_id = proto.codec("EStop").frame_id
        #: Monotonic time from which the watchdog counts: the newest valid setpoint's arrival
        #: (real time) or read (lockstep).
        self.last_setpoint: float | None = None
        #: The watchdog time of the mode (0: disabled).
        self.watchdog_s = config.active_watchdog_s
        self._stale_after_s = config.watchdog_s if config.watchdog_s > 0 else float("inf")
        #: Real time: ``latch(t)`` latches the drives' encoders at monotonic time ``t`` (the
        #: setpoint's arrival, the SYNC: :meth:`Firmware.latch_encoders`); None: the answer
        #: reports the drives' latest sample (lockstep, where the SYNC is the cycle boundary).
        self.latch: Callable[[float], None] | None = None

    # -- frames ---------------------------------------------------------------------------------
    def _lost(self, msg: can.Message) -> bool:
        """True if ``msg`` is lost on the emulated bus before the firmware sees it."""
        fw = self.firmware
        if fw.bus_down or (fw.faults.frame_faults and fw.faults.drop_rx(fw.t_s())):
            # in lockstep the host's setpoints are the clock: the world goes on for the cycle
            # although the firmware never saw the frame
            if (
                self.config.lockstep
                and msg.arbitration_id == self._setpoint_id
                and not msg.is_extended_id
            ):
                fw.advance(fw.steps_per_cycle)
            return True
        return False

    def _check(self, msg: can.Message) -> tuple[int, dict[str, Any]] | None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        result = self.rx.accept(msg.arbitration_id, bytes(msg.data))
        return None if result is None else (msg.arbitration_id, result[1])

    def on_frame(self, msg: can.Message, now: float) -> None:
        """Act on one frame read at monotonic time ``now`` (lockstep: every setpoint counts)."""
        self.on_frames((msg,), now)

    def on_frames(self, msgs: Sequence[can.Message], now: float) -> None:
        """Act on the frames read in one pass, oldest first (see the module docstring)."""
        if self.firmware.crashed:
            return
        newest: tuple[dict[str, Any], can.Message] | None = None
        estop = False
        for msg in msgs:
            if self._lost(msg):
                continue
            checked = self._check(msg)
            if checked is None:
                continue
            frame_id, values = checked
            if frame_id == self._setpoint_id:
                if self.config.lockstep:
                    self.on_setpoint(values, now, msg.timestamp)
                    continue
                if newest is not None:
                    self._answer_superseded(*newest)
                newest = (values, msg)
            elif frame_id == self._estop_id:
                estop = True
        if estop:
            self.firmware.trip_all(FaultCode.E_STOP)
        if newest is not None:
            self.on_setpoint(newest[0], now, newest[1].timestamp)

    def _answer_superseded(self, values: dict[str, Any], msg: can.Message) -> None:
        """A superseded setpoint is not acted upon, but one still fresh (younger than the
        watchdog time) is answered with the encoders now, as a drive answers every SYNC it
        reads: the host loses no answer to a late pass, only the setpoint's effect."""
        self.stats.superseded += 1
        stamp_s = msg.timestamp
        if stamp_s and self.wall_time() - stamp_s > self._stale_after_s:
            return
        fw = self.firmware
        fw.sample_encoders()
        self.reports.encoders(fw.drives, fw.pos_enc, fw.velocities(), int(values["Counter"]))

    def on_setpoint(self, values: dict[str, Any], now: float, stamp_s: float = 0.0) -> None:
        """Act on one valid setpoint received at wall time ``stamp_s`` (0: unknown)."""
        stats = self.stats
        fw = self.firmware
        delay_s = max(0.0, self.wall_time() - stamp_s) if stamp_s else 0.0
        self.lag.queue_delay(delay_s)
        if delay_s > fw.timing.cycle_s:
            stats.late += 1
        if self.config.lockstep:
            # the host has been waiting for this setpoint's answers since it arrived: the wait
            # was the mock's, so the watchdog counts from now
            received = now
        else:
            if delay_s > self._stale_after_s:
                stats.stale += 1
            # the watchdog counts from when the frame arrived, not from when it was read: a
            # stale setpoint leaves the deadline in the past, so it cannot keep a silent host's
            # drives on
            received = now - delay_s
        if self.last_setpoint is None or received > self.last_setpoint:
            self.last_setpoint = received
        fw.operational = True
        stats.setpoints += 1
        fw.set_mode(int(values["Mode"]))
        control = int(values["Control"])
        drives = fw.drives
        changed = [drive.command(control) for drive in drives] if control else None
        d1, d2, dx = drives
        d1.set_setpoint(float(values["CurrentY1"]))
        d2.set_setpoint(float(values["CurrentY2"]))
        dx.set_setpoint(float(values["CurrentX"]))
        by_drive = stats.setpoints_by_drive
        by_drive[0] += 1
        by_drive[1] += 1
        by_drive[2] += 1
        if self.latch is not None and stamp_s:  # set in real time only
            self.latch(received)
        else:
            fw.sample_encoders()
        self.reports.encoders(drives, fw.pos_enc, fw.velocities(), int(values["Counter"]))
        if changed is not None:
            for k in range(3):
                if changed[k]:
                    self.reports.status(k, drives[k])
        if self.config.lockstep:
            fw.advance(fw.steps_per_cycle)

    # -- watchdog -------------------------------------------------------------------------------
    def watchdog_deadline(self) -> float | None:
        """Monotonic time at which the watchdog expires, or None if it is not running."""
        wd = self.watchdog_s
        if wd <= 0 or self.last_setpoint is None or self.firmware.crashed:
            return None
        d1, d2, dx = self.firmware.drives
        if d1.armed or d2.armed or dx.armed:
            return self.last_setpoint + wd
        return None

    def check_watchdog(self, now: float) -> None:
        """Fault the armed drives if the watchdog expired at monotonic time ``now``."""
        deadline = self.watchdog_deadline()
        if deadline is None or now < deadline:
            return
        fw = self.firmware
        tripped = False
        for k, drive in enumerate(fw.drives):
            if drive.armed and drive.lose_connection(FaultCode.COMM_TIMEOUT):
                tripped = True
                self.reports.status(k, drive)
        if tripped:
            self.stats.watchdog_trips += 1
            if self.config.lockstep:
                fw.run_out()
