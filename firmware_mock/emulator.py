"""The bus loop: three drives, the plant and the host's bus, in one process.

Time
----
The plant advances in fixed steps (``plant_dt_s``, 10 kHz).  Every ``cycle_s`` of plant time
(the Setpoint's DBC cycle time, 1 ms) a *tick* runs: timed faults, the drives' supervision
(travel limits, skew guard, quick stop), the hand of the back-EMF mode, one Bemf sample, the
Truth frames, and every ``status_s`` / ``heartbeat_s`` (DBC) the Status and Heartbeat frames.
Because all of that is counted in plant time, it is exact and repeatable.

* **Real time** (default): plant time follows the wall clock.  The loop sleeps in the bus's
  receive until the next tick is due; whenever it wakes it first catches the plant up to the
  wall clock (with the currents that were in force), then handles the frame.  A setpoint is
  answered at once with the encoder state at that instant (as a drive answering SYNC does),
  and its currents act from the next plant step on.  If the process is starved for more than
  ``max_catch_up_s`` the plant skips the excess (counted as an overrun) instead of racing.
  While setpoints arrive every cycle the loop does not wake up for ticks: the next setpoint's
  catch-up runs the tick that fell due (its frames carry the state at the tick's instant and
  leave up to one cycle late).  A wake-up costs more CPU on a VM than a cycle's work.
* **Lockstep**: plant time advances only by valid setpoints, exactly one cycle each.  A
  setpoint is answered with the encoder state at its instant, then its currents act for one
  cycle and the tick at the end of that cycle runs.  Frames therefore depend on nothing but the
  sequence of setpoints, the parameters and the seed: two runs give identical frames.

Watchdog
--------
Wall clock in both modes: an armed drive (OPERATION_ENABLED or QUICK_STOP_ACTIVE) that has not
seen a valid setpoint for ``watchdog_s`` goes to FAULT / COMM_TIMEOUT (zero current, latched
until FAULT_RESET).  In lockstep no plant time passes without setpoints, so only the wall clock
can notice a silent host; it stays deterministic as long as the host keeps its setpoints
closer together than the watchdog time (pass a generous ``--watchdog-ms`` to lockstep runs that
may stall, or 0 to disable it).  The loop's receive timeout ends at the watchdog deadline, so
the fault is noticed within scheduling latency of the deadline; a Status frame of every drive
whose state changed is sent at once (event), not only at the next 100 Hz slot.

Heartbeats
----------
One BOOTUP heartbeat per drive at start; then every ``heartbeat_s`` of plant time with
PRE_OPERATIONAL before the first valid setpoint and OPERATIONAL after.  In lockstep, while no
setpoint has arrived for a heartbeat period of wall time, heartbeats are also sent on the wall
clock, so a host can discover an idle mock; these are the only frames of a lockstep run that
depend on the wall clock.
"""

from __future__ import annotations

import contextlib
import heapq
import math
import random
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can

from firmware_mock.bemf import BemfConfig, BemfSampler, Hand, HandMotion
from firmware_mock.config import DRIVE_NAMES, BusTiming, MockConfig, bus_timing
from firmware_mock.drive import (
    Drive,
    DriveConfig,
    DriveState,
    FaultCode,
    Mode,
    check_enums,
    skew_exceeded,
)
from firmware_mock.faults import FaultInjector, TimedEvent, parse_faults
from firmware_mock.plant import Machine, build_machine
from hdrive_hil.errors import DbcError, TransportError
from hdrive_hil.protocol.e2e import e2e_crc

if TYPE_CHECKING:
    from hdrive_hil.protocol import Protocol
    from hdrive_hil.transport import Transport

__all__ = ["Emulator", "EmulatorStats", "StopFlag"]

_NODE_BOOTUP = 0
_NODE_OPERATIONAL = 5
_NODE_PRE_OPERATIONAL = 127
_POS_MAX_M = 8.388607
_POS_MIN_M = -8.388608
_CUR_MAX_A = 8.191
_CUR_MIN_A = -8.192
_V_MAX = 327.67
_V_MIN = -327.68
_YAW_MAX = 0.8388607
_YAW_MIN = -0.8388608


def _clamp(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else value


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


@dataclass
class EmulatorStats:
    """What the loop did (printed at exit)."""

    cycles: int = 0
    setpoints: int = 0
    frames_sent: int = 0
    send_errors: int = 0
    recv_errors: int = 0
    overruns: int = 0
    watchdog_trips: int = 0
    e2e_rejected: dict[str, int] = field(default_factory=dict)
    unknown_id: int = 0
    faults: dict[str, int] = field(default_factory=dict)

    def summary(self) -> str:
        """One line."""
        rejected = sum(self.e2e_rejected.values())
        return (
            f"{self.cycles} cycles, {self.setpoints} setpoints, {self.frames_sent} frames sent, "
            f"{rejected} setpoints rejected by E2E {self.e2e_rejected}, "
            f"{self.watchdog_trips} watchdog trips, {self.overruns} overruns, "
            f"{self.send_errors} send errors, injected {self.faults}"
        )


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
        check_enums(proto)
        self.config = config
        self.proto = proto
        self.transport = transport
        self.clock = clock
        self.timing: BusTiming = bus_timing(proto)
        self.machine = machine or build_machine(
            config.plant_params, config.perturb, config.seed, config.plant_dt_s
        )
        self.plant = self.machine.plant
        self.bemf_config = bemf_config or BemfConfig()
        self.stats = EmulatorStats()
        self.faults = FaultInjector(
            parse_faults(config.faults, {c.name: int(c) for c in FaultCode}), config.seed
        )
        self.max_catch_up_s = 0.1

        timing = self.timing
        dt = self.plant.dt_s
        self.steps_per_cycle = round(timing.cycle_s / dt)
        if self.steps_per_cycle < 1 or abs(self.steps_per_cycle * dt - timing.cycle_s) > 1e-9:
            raise DbcError(
                f"Setpoint cycle time {timing.cycle_s} s is not a whole number of plant steps "
                f"of {dt} s"
            )
        self.status_every = timing.every(timing.status_s)
        self.heartbeat_every = timing.every(timing.heartbeat_s)

        m = self.machine
        self.drives: tuple[Drive, Drive, Drive] = tuple(  # type: ignore[assignment]
            Drive(
                DriveConfig(
                    name=name,
                    current_limit_a=m.current_limit_a,
                    travel_min_m=m.travel_m[k][0],
                    travel_max_m=m.travel_m[k][1],
                    k_f_n_per_a=m.motors[k].k_f_n_per_a,
                    dt_s=dt,
                    bandwidth_hz=config.current_bandwidth_hz,
                )
            )
            for k, name in enumerate(DRIVE_NAMES)
        )
        self.skew_limit_m = m.skew_limit_m

        # -- codecs and prepared values (nothing of this is rebuilt per cycle) -------------
        self._rx = proto.receiver(["EStop", "Setpoint", "Heartbeat_HOST"])
        self._setpoint_id = proto.codec("Setpoint").frame_id
        self._estop_id = proto.codec("EStop").frame_id
        self._enc_tx = [proto.sender(f"Encoder_{n}") for n in DRIVE_NAMES]
        self._status_tx = [proto.sender(f"Status_{n}") for n in DRIVE_NAMES]
        self._bemf_codec = [proto.codec(f"Bemf_{n}") for n in DRIVE_NAMES]
        self._hb_codec = [proto.codec(f"Heartbeat_{n}") for n in DRIVE_NAMES]
        self._truth_c = proto.codec("Truth_Carriages")
        self._truth_b = proto.codec("Truth_Beam")
        self._enc_values: list[dict[str, Any]] = [
            {"Enabled": 0, "Fault": 0, "LimitActive": 0, "Warning": 0, "Position": 0.0,
             "Velocity": 0.0}
            for _ in DRIVE_NAMES
        ]  # fmt: skip
        self._status_values: list[dict[str, Any]] = [
            {"State": 0, "FaultCode": 0, "Mode": 0, "CurrentMeasured": 0.0,
             "DcBusVoltage": config.dc_bus_v, "Temperature": config.temperature_degc}
            for _ in DRIVE_NAMES
        ]  # fmt: skip
        self._hb_values = {"NodeState": _NODE_BOOTUP, "Sequence": 0}
        self._bemf_values = {"SampleIndex": 0, "Position": 0.0, "LineVoltageAB": 0.0,
                             "LineVoltageBC": 0.0}  # fmt: skip
        self._truth_c_values = {"PositionY1": 0.0, "PositionY2": 0.0, "Sequence": 0}
        self._truth_b_values = {"PositionX": 0.0, "Yaw": 0.0, "Sequence": 0}
        self._last_counter: dict[int, int] = {}
        #: (drive, its value dict, pack function, frame id) per encoder frame, in bus order.
        self._enc_plan = tuple(
            (drive, values, tx.pack_with_counter, tx.codec.frame_id)
            for drive, values, tx in zip(self.drives, self._enc_values, self._enc_tx, strict=True)
        )
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._messages: dict[int, can.Message] = {}
        #: Frames of ticks run while catching up for an incoming frame, sent after its answer.
        self._held: list[can.Message | tuple[int, bytes]] | None = None
        self._resolution_m = tuple(d.config.encoder_resolution_m for d in self.drives)
        self._delay_seq = 0
        self._fd = config.fd

        # -- run state ----------------------------------------------------------------------
        self._steps_to_tick = self.steps_per_cycle
        self._hand: Hand | None = None
        self._hand_axis = -1
        self._hand_current_a = [0.0, 0.0, 0.0]
        self._sampler: BemfSampler | None = None
        self._bemf_index = 0
        self._mode = int(Mode.CURRENT)
        self._rng_hand = random.Random(f"hdrive-mock:{config.seed}:hand")
        self._rng_adc = random.Random(f"hdrive-mock:{config.seed}:adc")
        self._hb_seq = 0
        self._operational = False
        self._last_setpoint_wall: float | None = None
        self._last_hb_wall = -math.inf
        self._crashed = False
        self._bus_down = False
        self._silent = False  # crashed or bus down: neither send nor receive
        self._steps_done = 0
        self._t0_wall = 0.0
        self._pos_enc = [0.0, 0.0, 0.0]
        self._sampled_vel = [0.0, 0.0, 0.0]

    # ----------------------------------------------------------------------------------------
    # sending
    # ----------------------------------------------------------------------------------------
    def _new_message(self, frame_id: int, data: bytes) -> can.Message:
        return can.Message(
            arbitration_id=frame_id,
            data=data,
            is_extended_id=False,
            is_fd=self._fd,
            bitrate_switch=self._fd,
        )

    def _send(self, frame_id: int, data: bytes, is_e2e: bool) -> None:
        if self._silent:
            return
        faults = self.faults
        if not faults.frame_faults:
            held = self._held
            if held is not None:
                held.append((frame_id, data))
            else:
                self._transmit(self._prepared(frame_id, data))
            return
        d = faults.tx(self._t_s(), is_e2e)
        if d.drop:
            return
        if d.repeat_counter:
            last = self._last_counter.get(frame_id)
            if last is not None:
                buf = bytearray(data)
                buf[1] = (buf[1] & 0xF0) | last
                buf[0] = e2e_crc(frame_id, memoryview(buf)[1:])
                data = bytes(buf)
        if d.corrupt_crc:
            data = bytes([data[0] ^ 0x5A]) + data[1:]
        if is_e2e:
            self._last_counter[frame_id] = data[1] & 0x0F
        msg = self._new_message(frame_id, data)
        if d.delay_s > 0:
            self._delay_seq += 1
            heapq.heappush(self._delayed, (self.clock() + d.delay_s, self._delay_seq, msg))
            return
        self._transmit(msg)

    def _prepared(self, frame_id: int, data: bytes) -> can.Message:
        """The hot path's Message: one per identifier, refilled (every transport has copied or
        serialised it when ``send()`` returns, so it can be reused at once)."""
        msg = self._messages.get(frame_id)
        if msg is None:
            msg = self._messages[frame_id] = self._new_message(frame_id, data)
        else:
            msg.data = data  # type: ignore[assignment]  # bytes work where bytearray does
            msg.dlc = len(data)
        return msg

    def _transmit(self, msg: can.Message) -> None:
        if self._held is not None:
            self._held.append(msg)
            return
        try:
            self.transport.send(msg, 0.005)
        except TransportError as err:
            self._send_failed(err)
            return
        self.stats.frames_sent += 1

    def _send_failed(self, err: TransportError) -> None:
        """Count a failed send; say so on stderr the first time only."""
        self.stats.send_errors += 1
        if self.stats.send_errors == 1:
            print(f"firmware_mock: send failed: {err}", file=sys.stderr)

    def _release(self, frames: list[can.Message | tuple[int, bytes]]) -> None:
        """Stop holding frames and send ``frames`` as one burst (``Transport.send_many``: one
        datagram on the loopback bus, so a sleeping peer is woken once, not per frame)."""
        self._held = None
        if not frames:
            return
        prepared = self._prepared
        seen: set[int] = set()
        msgs: list[can.Message] = []
        for frame in frames:
            if type(frame) is tuple:
                frame_id, data = frame
                # a prepared Message is reused per identifier: a second frame with the same
                # identifier in one burst needs its own
                msg = (
                    self._new_message(frame_id, data)
                    if frame_id in seen
                    else prepared(frame_id, data)
                )
                seen.add(frame_id)
            else:
                msg = frame  # type: ignore[assignment]
            msgs.append(msg)
        try:
            self.transport.send_many(msgs, 0.005)
        except TransportError as err:
            self._send_failed(err)
            return
        self.stats.frames_sent += len(msgs)

    def _flush_delayed(self, now: float) -> None:
        delayed = self._delayed
        while delayed and delayed[0][0] <= now:
            _, _, msg = heapq.heappop(delayed)
            if not self._silent:
                self._transmit(msg)

    def _send_encoders(self, counter: int) -> None:
        plant = self.plant
        vel = (plant.v_y1_mps, plant.v_y2_mps, plant.v_x_mps)
        pos = self._pos_enc
        send = self._send
        for k, (drive, values, pack, frame_id) in enumerate(self._enc_plan):
            state = drive.state
            values["Enabled"] = 1 if state is DriveState.OPERATION_ENABLED else 0
            values["Fault"] = 1 if state is DriveState.FAULT else 0
            values["LimitActive"] = 1 if drive.limit_active else 0
            values["Warning"] = 1 if drive.saturated or drive.skew_warning else 0
            p = pos[k]
            values["Position"] = (
                _POS_MAX_M if p > _POS_MAX_M else _POS_MIN_M if p < _POS_MIN_M else p
            )
            v = vel[k]
            values["Velocity"] = (
                _POS_MAX_M if v > _POS_MAX_M else _POS_MIN_M if v < _POS_MIN_M else v
            )
            send(frame_id, pack(values, counter), True)

    def _send_status(self, k: int) -> None:
        drive = self.drives[k]
        values = self._status_values[k]
        values["State"] = int(drive.state)
        values["FaultCode"] = int(drive.fault_code)
        values["Mode"] = 1 if drive.bemf else 0
        values["CurrentMeasured"] = _clamp(drive.current_a, _CUR_MIN_A, _CUR_MAX_A)
        tx = self._status_tx[k]
        self._send(tx.codec.frame_id, tx.pack(values), True)

    def _send_heartbeats(self, node_state: int) -> None:
        values = self._hb_values
        values["NodeState"] = node_state
        values["Sequence"] = self._hb_seq
        self._hb_seq = (self._hb_seq + 1) & 0xFF
        for codec in self._hb_codec:
            self._send(codec.frame_id, codec.encode(values), False)
        self._last_hb_wall = self.clock()

    def _send_truth(self, cycle: int) -> None:
        plant = self.plant
        seq = cycle & 0xFF
        c = self._truth_c_values
        c["PositionY1"] = _clamp(plant.y1_m, _POS_MIN_M, _POS_MAX_M)
        c["PositionY2"] = _clamp(plant.y2_m, _POS_MIN_M, _POS_MAX_M)
        c["Sequence"] = seq
        self._send(self._truth_c.frame_id, self._truth_c.encode(c), False)
        b = self._truth_b_values
        b["PositionX"] = _clamp(plant.x_m, _POS_MIN_M, _POS_MAX_M)
        b["Yaw"] = _clamp(plant.yaw_rad, _YAW_MIN, _YAW_MAX)
        b["Sequence"] = seq
        self._send(self._truth_b.frame_id, self._truth_b.encode(b), False)

    # ----------------------------------------------------------------------------------------
    # the plant and the tick
    # ----------------------------------------------------------------------------------------
    def _t_s(self) -> float:
        """Plant time (s), from the step count."""
        return self._steps_done * self.plant.dt_s

    def _sample_encoders(self) -> None:
        plant = self.plant
        d1, d2, dx = self.drives
        r1, r2, rx = self._resolution_m
        enc = self._pos_enc
        enc[0] = d1.encoder_counts(plant.y1_m) * r1
        enc[1] = d2.encoder_counts(plant.y2_m) * r2
        enc[2] = dx.encoder_counts(plant.x_m) * rx

    def _advance(self, n_steps: int) -> None:
        """Run ``n_steps`` plant steps with the drives' current loops, ticking on the way."""
        plant = self.plant
        step = plant.step
        d1, d2, dx = self.drives
        a1, a2, ax = d1.alpha, d2.alpha, dx.alpha
        while n_steps > 0:
            k = min(n_steps, self._steps_to_tick)
            r1 = d1.reference_a(plant.y1_m, plant.v_y1_mps)
            r2 = d2.reference_a(plant.y2_m, plant.v_y2_mps)
            rx = dx.reference_a(plant.x_m, plant.v_x_mps)
            c1, c2, cx = d1.current_a, d2.current_a, dx.current_a
            h1, h2, hx = self._hand_current_a
            for _ in range(k):
                c1 = r1 + (c1 - r1) * a1
                c2 = r2 + (c2 - r2) * a2
                cx = rx + (cx - rx) * ax
                step(c1 + h1, c2 + h2, cx + hx)
            d1.current_a, d2.current_a, dx.current_a = c1, c2, cx
            self._steps_done += k
            n_steps -= k
            self._steps_to_tick -= k
            if self._steps_to_tick == 0:
                self._steps_to_tick = self.steps_per_cycle
                self._tick()

    def _tick(self) -> None:
        """Work at the end of every cycle of plant time (see the module docstring)."""
        stats = self.stats
        stats.cycles += 1
        cycle = stats.cycles
        plant = self.plant
        t_s = self._t_s()
        if self.faults.active:
            for event in self.faults.due(t_s + 1e-9):
                self._fire(event)
        self._sample_encoders()
        changed = [False, False, False]
        vel = (plant.v_y1_mps, plant.v_y2_mps, plant.v_x_mps)
        for k, drive in enumerate(self.drives):
            if drive.supervise(self._pos_enc[k]):
                changed[k] = True
            if drive.quick_stop_progress(vel[k], self.timing.cycle_s):
                changed[k] = True
        y1, y2 = self.drives[0], self.drives[1]
        skew = abs(self._pos_enc[0] - self._pos_enc[1])
        warn = skew > 0.8 * self.skew_limit_m
        y1.skew_warning = y2.skew_warning = warn
        if (y1.armed or y2.armed) and skew_exceeded(
            self._pos_enc[0], self._pos_enc[1], self.skew_limit_m
        ):
            changed[0] |= y1.trip(FaultCode.SKEW)
            changed[1] |= y2.trip(FaultCode.SKEW)
        if self._hand is not None:
            k = self._hand_axis
            pos = (plant.y1_m, plant.y2_m, plant.x_m)[k]
            self._hand_current_a[k] = self._hand.equivalent_current_a(t_s, pos, vel[k])
        if self._sampler is not None:
            self._send_bemf()
        self._send_truth(cycle)
        status_due = cycle % self.status_every == 0
        for k in range(3):
            if status_due or changed[k]:
                self._send_status(k)
        if cycle % self.heartbeat_every == 0:
            self._send_heartbeats(_NODE_OPERATIONAL if self._operational else _NODE_PRE_OPERATIONAL)

    def _send_bemf(self) -> None:
        sampler = self._sampler
        assert sampler is not None
        k = self._hand_axis
        plant = self.plant
        pos = (plant.y1_m, plant.y2_m, plant.x_m)[k]
        vel = (plant.v_y1_mps, plant.v_y2_mps, plant.v_x_mps)[k]
        u_ab, u_bc = sampler.sample(pos, vel)
        values = self._bemf_values
        values["SampleIndex"] = self._bemf_index
        self._bemf_index = (self._bemf_index + 1) & 0xFF
        values["Position"] = _clamp(self._pos_enc[k], _POS_MIN_M, _POS_MAX_M)
        values["LineVoltageAB"] = _clamp(u_ab, _V_MIN, _V_MAX)
        values["LineVoltageBC"] = _clamp(u_bc, _V_MIN, _V_MAX)
        codec = self._bemf_codec[k]
        self._send(codec.frame_id, codec.encode(values), False)

    def _set_mode(self, mode: int) -> None:
        if mode == self._mode:
            return
        self._mode = mode
        axis = mode - 1 if Mode.BEMF_Y1 <= mode <= Mode.BEMF_X else -1
        for k, drive in enumerate(self.drives):
            drive.bemf = k == axis
            if drive.bemf:
                drive.current_a = 0.0
        self._hand_current_a = [0.0, 0.0, 0.0]
        if axis < 0:
            self._hand = None
            self._sampler = None
            self._hand_axis = -1
            return
        m = self.machine
        motor = m.motors[axis]
        plant = self.plant
        start = (plant.y1_m, plant.y2_m, plant.x_m)[axis]
        lo, hi = m.travel_m[axis]
        reach = self.bemf_config.amplitude_pitches * motor.pole_pitch_m
        center = _clamp(start, lo + reach, hi - reach) if hi - lo > 2 * reach else 0.5 * (lo + hi)
        motion = HandMotion(
            center, motor.pole_pitch_m, start, self._t_s(), self._rng_hand, self.bemf_config
        )
        self._hand = Hand(motion, m.axis_mass_kg(axis), motor.k_f_n_per_a, self.bemf_config)
        self._hand_axis = axis
        self._sampler = BemfSampler(motor, self._rng_adc, self.bemf_config)

    # ----------------------------------------------------------------------------------------
    # faults
    # ----------------------------------------------------------------------------------------
    def _fire(self, event: TimedEvent) -> None:
        item = event.item
        self.stats.faults[event.kind] = self.stats.faults.get(event.kind, 0) + 1
        if event.kind == "crash":
            self._crashed = self._silent = True
            for drive in self.drives:  # a crashed controller's power stage is off
                drive.trip(FaultCode.INTERNAL)
        elif event.kind == "encoder-jump":
            self.drives[DRIVE_NAMES.index(item.axis)].encoder_offset_m += item.jump_m
        elif event.kind == "drive-fault":
            k = DRIVE_NAMES.index(item.axis)
            if self.drives[k].trip(item.code):
                self._send_status(k)
        elif event.kind == "bus-down":
            self._set_bus(up=False)
        elif event.kind == "bus-up":
            self._set_bus(up=True)

    def _set_bus(self, *, up: bool) -> None:
        if self.transport.interface == "socketcan":
            state = "up" if up else "down"
            try:
                subprocess.run(
                    ["ip", "link", "set", self.transport.channel, state],
                    check=True,
                    capture_output=True,
                    timeout=2.0,
                )
            except (OSError, subprocess.SubprocessError) as err:
                print(
                    f"firmware_mock: bus-{state}: ip link set {self.transport.channel} {state} "
                    f"failed ({err}); emulating it by going silent",
                    file=sys.stderr,
                )
        self._bus_down = not up
        self._silent = self._crashed or self._bus_down

    # ----------------------------------------------------------------------------------------
    # receiving
    # ----------------------------------------------------------------------------------------
    def _on_frame(self, msg: can.Message, now: float) -> None:
        if self._crashed:
            return
        if self._bus_down or (self.faults.frame_faults and self.faults.drop_rx(self._t_s())):
            # lost on the emulated bus.  In lockstep the host's setpoints are the clock: the
            # world goes on for the cycle although the firmware never saw the frame
            if (
                self.config.lockstep
                and msg.arbitration_id == self._setpoint_id
                and not msg.is_extended_id
            ):
                self._advance(self.steps_per_cycle)
            return
        frame_id = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return
        result = self._rx.accept(frame_id, bytes(msg.data))
        if result is None:
            return
        if frame_id == self._setpoint_id:
            self._on_setpoint(result[1], now)
        elif frame_id == self._estop_id:
            for k, drive in enumerate(self.drives):
                if drive.trip(FaultCode.E_STOP):
                    self._send_status(k)

    def _on_setpoint(self, values: dict[str, Any], now: float) -> None:
        self._last_setpoint_wall = now
        self._operational = True
        self.stats.setpoints += 1
        self._set_mode(int(values["Mode"]))
        control = int(values["Control"])
        changed = [drive.command(control) for drive in self.drives] if control else None
        d1, d2, dx = self.drives
        d1.set_setpoint(float(values["CurrentY1"]))
        d2.set_setpoint(float(values["CurrentY2"]))
        dx.set_setpoint(float(values["CurrentX"]))
        self._sample_encoders()
        self._send_encoders(int(values["Counter"]))
        if changed is not None:
            for k in range(3):
                if changed[k]:
                    self._send_status(k)
        if self.config.lockstep:
            self._advance(self.steps_per_cycle)

    def _check_watchdog(self, now: float) -> None:
        deadline = self._watchdog_deadline()
        if deadline is None or now < deadline:
            return
        tripped = False
        for k, drive in enumerate(self.drives):
            if drive.armed and drive.trip(FaultCode.COMM_TIMEOUT):
                tripped = True
                self._send_status(k)
        if tripped:
            self.stats.watchdog_trips += 1

    def _watchdog_deadline(self) -> float | None:
        wd = self.config.watchdog_s
        if wd <= 0 or self._last_setpoint_wall is None or self._crashed:
            return None
        d1, d2, dx = self.drives
        if d1.armed or d2.armed or dx.armed:
            return self._last_setpoint_wall + wd
        return None

    # ----------------------------------------------------------------------------------------
    # the loop
    # ----------------------------------------------------------------------------------------
    def start(self) -> None:
        """Boot the drives and announce them (BOOTUP heartbeat, first Status)."""
        self._t0_wall = self.clock()
        for drive in self.drives:
            drive.boot()
        self._sample_encoders()
        self._send_heartbeats(_NODE_BOOTUP)
        for k in range(3):
            self._send_status(k)

    def _catch_up(self, now: float) -> None:
        plant = self.plant
        target = math.floor((now - self._t0_wall) / plant.dt_s + 1e-9)
        behind = target - self._steps_done
        if behind <= 0:
            return
        limit = round(self.max_catch_up_s / plant.dt_s)
        if behind > limit:  # starved: skip the excess rather than race to catch up
            self.stats.overruns += 1
            self._t0_wall += (behind - limit) * plant.dt_s
            behind = limit
        self._advance(behind)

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
        recv = self.transport.recv
        lockstep = self.config.lockstep
        dt = self.plant.dt_s
        self.start()
        end = math.inf if self.config.duration_s is None else self._t0_wall + self.config.duration_s
        hb_s = self.timing.heartbeat_s
        cycle_s = self.timing.cycle_s
        while not stop.stopped:
            now = clock()
            if now >= end:
                stop.set("duration")
                break
            if not lockstep:
                self._held = []
                self._catch_up(now)
                self._release(self._held)
                wake = self._t0_wall + (self._steps_done + self._steps_to_tick) * dt
                last = self._last_setpoint_wall
                if last is not None and now - last < 2.0 * cycle_s:
                    # setpoints are flowing: the next one's catch-up runs the due tick, so
                    # do not wake for it (a wake-up costs more CPU here than a cycle's work)
                    wake += cycle_s
            else:
                wake = now + poll_s
                last = self._last_setpoint_wall
                if (last is None or now - last >= hb_s) and now - self._last_hb_wall >= hb_s:
                    self._send_heartbeats(
                        _NODE_OPERATIONAL if self._operational else _NODE_PRE_OPERATIONAL
                    )
            deadline = self._watchdog_deadline()
            if deadline is not None and deadline < wake:
                wake = deadline
            if self._delayed and self._delayed[0][0] < wake:
                wake = self._delayed[0][0]
            wake = min(wake, now + poll_s, end)
            try:
                msg = recv(max(0.0, wake - now))
            except TransportError as err:
                self.stats.recv_errors += 1
                if self.stats.recv_errors == 1:
                    print(f"firmware_mock: receive failed: {err}", file=sys.stderr)
                time.sleep(min(poll_s, 0.001))
                msg = None
            now = clock()
            if msg is not None:
                # Everything a frame causes goes out as one tight burst after the work, the
                # answer first and the frames of ticks run while catching up after it: a
                # sleeping peer is then woken once per cycle, which is what costs the sender
                # most CPU on a VM.
                ticks: list[can.Message | tuple[int, bytes]] = []
                if not lockstep:
                    self._held = ticks
                    self._catch_up(now)
                self._held = []
                self._on_frame(msg, now)
                answer = self._held
                self._release(answer)
                self._release(ticks)
            if self._delayed:
                self._flush_delayed(now)
            self._check_watchdog(now)
        self._finish()
        return self.stats

    def _finish(self) -> None:
        stats = self.stats
        rx = self._rx.stats
        stats.e2e_rejected = dict(rx.e2e_rejected)
        stats.unknown_id = rx.unknown_id
        stats.faults.update({k: v for k, v in self.faults.counts.items() if v})
        with contextlib.suppress(TransportError):
            for _, _, msg in sorted(self._delayed):
                if not self._silent:
                    self.transport.send(msg, 0.005)
        self._delayed.clear()


def run_mock(config: MockConfig, stop: StopFlag | None = None, *, quiet: bool = False) -> int:
    """Run the mock until SIGINT/SIGTERM, ``stop`` or ``config.duration_s``; the CLI's body.

    Everything that can be wrong with the options (parameter file, fault spec, DBC) is checked
    before the bus is opened.  The bus is shut down (idempotently, frame log flushed) on every
    way out.

    Parameters
    ----------
    config : MockConfig
    stop : StopFlag, optional
        Stop flag (default: a new one, set by SIGINT and SIGTERM).
    quiet : bool
        Do not print the one-line summary to stderr at exit.

    Returns
    -------
    int
        Exit status (0).

    Raises
    ------
    HdriveError
        Bad options, parameters, fault spec or bus.
    """
    import gc
    import signal
    import threading

    from hdrive_hil.protocol import load_protocol
    from hdrive_hil.transport import open_transport

    proto = load_protocol()
    check_enums(proto)
    bus_timing(proto)
    parse_faults(config.faults, {c.name: int(c) for c in FaultCode})
    machine = build_machine(config.plant_params, config.perturb, config.seed, config.plant_dt_s)
    stop = stop or StopFlag()
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            name = signal.Signals(signum).name

            def handler(_signum: int, _frame: Any, name: str = name) -> None:
                stop.set(name)

            previous[signum] = signal.signal(signum, handler)
    try:
        with open_transport(
            config.interface, config.channel, fd=config.fd, log_path=config.log_path
        ) as transport:
            emulator = Emulator(config, proto, transport, machine=machine)
            gc.collect()
            gc.freeze()  # the start-up objects never need scanning again
            stats = emulator.run(stop)
    finally:
        for number, old in previous.items():
            signal.signal(number, old)
    if not quiet:
        mode = "lockstep" if config.lockstep else "real time"
        print(
            f"firmware_mock: stopped ({stop.reason or 'done'}), {mode}: {stats.summary()}",
            file=sys.stderr,
        )
    return 0
