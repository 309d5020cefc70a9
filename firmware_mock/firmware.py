"""The three drives' firmware with the plant behind them, in plant time.

The plant advances in fixed steps (``plant_dt_s``, 10 kHz) through the drives' emulation
(:func:`hdrive_hil.model.drive.run_steps`: current loops, limits).  Every ``cycle_s`` of plant
time (the Setpoint's DBC cycle time, 1 ms) a *tick* runs: timed faults, the drives' supervision
(travel limits, skew guard, quick stop), the hand of the back-EMF mode, one Bemf sample, the
Truth frames, and every ``status_s`` / ``heartbeat_s`` (DBC) the Status and Heartbeat frames.
Because all of that is counted in plant time, it is exact and repeatable.  When plant time
advances is the loop's business (:mod:`firmware_mock.emulator`); what a setpoint does, the
receiver's (:mod:`firmware_mock.receive`).
"""

from __future__ import annotations

import random
import subprocess
import sys
from typing import TYPE_CHECKING

from firmware_mock.bemf import BemfConfig, BemfSampler, Hand, HandMotion, hand_profile
from firmware_mock.drive import Drive, DriveConfig, skew_exceeded
from firmware_mock.home_sensors import HomeSensor
from firmware_mock.stops import StopMonitor
from hdrive_hil.errors import DbcError, ModelError
from hdrive_hil.model.drive import run_steps
from hdrive_hil.model.sensing import Encoder
from hdrive_hil.protocol.enums import AXES, AXIS_INDEX, FaultCode, Mode, NodeState

if TYPE_CHECKING:
    from firmware_mock.config import BusTiming, MockConfig
    from firmware_mock.faults import FaultInjector, TimedEvent
    from firmware_mock.plant import Machine
    from firmware_mock.reports import Reports
    from firmware_mock.sender import FrameSender
    from firmware_mock.stats import EmulatorStats
    from hdrive_hil.transport import Transport

__all__ = ["Firmware"]


def _clamp(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else value


class Firmware:
    """Drives, plant and the tick (see the module docstring).

    Parameters
    ----------
    config : MockConfig
    machine : Machine
        The plant and its parameters.
    timing : BusTiming
        Periods from the DBC.
    reports : Reports
        Builds and sends the frames.
    sender : FrameSender
        Its ``silent`` flag follows crash and bus-down.
    faults : FaultInjector
    stats : EmulatorStats
    transport : Transport
        For ``bus-down`` on socketcan (``ip link set ... down``).
    bemf_config : BemfConfig
    """

    def __init__(
        self,
        config: MockConfig,
        machine: Machine,
        timing: BusTiming,
        reports: Reports,
        sender: FrameSender,
        faults: FaultInjector,
        stats: EmulatorStats,
        transport: Transport,
        bemf_config: BemfConfig,
    ) -> None:
        self.machine = machine
        self.plant = machine.plant
        self.timing = timing
        self.reports = reports
        self.sender = sender
        self.faults = faults
        self.stats = stats
        self.transport = transport
        self.bemf_config = bemf_config
        #: ``--hand-x``: the hand that takes X in back-EMF mode even with other drives powered.
        self.hand_x = hand_profile(config.hand_x, bemf_config) if config.hand_x else None
        dt = self.plant.dt_s
        self.steps_per_cycle = round(timing.cycle_s / dt)
        if self.steps_per_cycle < 1 or abs(self.steps_per_cycle * dt - timing.cycle_s) > 1e-9:
            raise DbcError(
                f"Setpoint cycle time {timing.cycle_s} s is not a whole number of plant steps "
                f"of {dt} s"
            )
        self.status_every = timing.every(timing.status_s)
        self.heartbeat_every = timing.every(timing.heartbeat_s)
        m = machine
        self.drives: tuple[Drive, Drive, Drive] = tuple(  # type: ignore[assignment]
            Drive(
                DriveConfig(
                    name=name,
                    current_limit_a=m.current_limit_a,
                    travel_min_m=m.travel_m[k][0],
                    travel_max_m=m.travel_m[k][1],
                    dt_s=dt,
                    # a drive holds its own configuration: the plant's parameter file's
                    bandwidth_hz=m.params.drive.current_bandwidth_hz,
                    encoder_resolution_m=m.params.drive.encoder_resolution_m,
                    quick_stop_decel_mps2=m.params.drive.quick_stop_decel_mps2,
                    quick_stop_gain_a_s_per_m=m.params.drive.quick_stop_gain_a_s_per_m,
                    abort_connection_option=m.params.drive.abort_connection_option,
                )
            )
            for k, name in enumerate(AXES)
        )
        homing = m.params.homing
        # incremental scales: at power-on both Y encoders read the same position, however
        # skewed the gantry was left (homing measures the skew from the index marks)
        self.drives[0].encoder_offset_m = 0.5 * homing.start_skew_m
        self.drives[1].encoder_offset_m = -0.5 * homing.start_skew_m
        self._emulations = tuple(d.emulation for d in self.drives)
        plant0 = self.plant
        self.home_sensors: tuple[HomeSensor, HomeSensor, HomeSensor] = tuple(  # type: ignore[assignment]
            HomeSensor(
                homing.switch_m(k),
                homing.index_m(k),
                homing.index_pitch_m,
                e.encoder_counts,
                m.params.drive.encoder_resolution_m,
                pos,
            )
            for k, (e, pos) in enumerate(
                zip(self._emulations, (plant0.y1_m, plant0.y2_m, plant0.x_m), strict=True)
            )
        )
        self.home_every = timing.every(timing.home_s)
        sensing = m.params.sensing
        #: Drive-realistic sensing (the default) or the comparison's ideal sensing.
        self.ideal_sensing = sensing.ideal
        self.steps_per_sample = sensing.steps_per_sample(dt)
        if self.steps_per_cycle % self.steps_per_sample:
            raise ModelError(
                f"sensing.sample_hz = {sensing.sample_hz:g} Hz does not divide the Setpoint "
                f"cycle of {timing.cycle_s} s"
            )
        rng_enc = random.Random(f"hdrive-mock:{config.seed}:encoder")
        res = m.params.drive.encoder_resolution_m
        self.encoders: tuple[Encoder, Encoder, Encoder] = tuple(  # type: ignore[assignment]
            Encoder(sensing, e.encoder_counts, res, self.steps_per_sample * dt, rng_enc)
            for e in self._emulations
        )
        self.steps_to_sample = self.steps_per_sample
        #: Rms of the drives' sampling instant about the SYNC (``sensing.sync_jitter_s``).
        self.sync_jitter_s = 0.0 if sensing.ideal else sensing.sync_jitter_s
        self._rng_sync = random.Random(f"hdrive-mock:{config.seed}:sync")
        self.skew_limit_m = m.skew_limit_m
        #: Plant steps run since start.
        self.steps_done = 0
        self.steps_to_tick = self.steps_per_cycle
        #: A valid setpoint has been seen (heartbeats say OPERATIONAL).
        self.operational = False
        self.crashed = False
        self.bus_down = False
        #: Encoder readings (m) at the last sample.
        self.pos_enc = [0.0, 0.0, 0.0]
        self._mode = int(Mode.CURRENT)
        self._hand: Hand | None = None
        self._hand_axis = -1
        self._hand_forced = False
        self._hand_current_a = [0.0, 0.0, 0.0]
        self._sampler: BemfSampler | None = None
        self._rng_hand = random.Random(f"hdrive-mock:{config.seed}:hand")
        self._rng_adc = random.Random(f"hdrive-mock:{config.seed}:adc")
        #: The stops seen so far, measured on the plant (``mock --report``).
        self.stop_monitor = StopMonitor()

    # -- time and measurements ------------------------------------------------------------------
    def t_s(self) -> float:
        """Plant time (s), from the step count."""
        return self.steps_done * self.plant.dt_s

    @property
    def node_state(self) -> NodeState:
        """What the periodic heartbeats say."""
        return NodeState.OPERATIONAL if self.operational else NodeState.PRE_OPERATIONAL

    def true_velocities(self) -> tuple[float, float, float]:
        """The plant's velocities of Y1, Y2, X (m/s): physics (the hand, the back-EMF), and
        truth for scoring; no drive measures them."""
        plant = self.plant
        return plant.v_y1_mps, plant.v_y2_mps, plant.v_x_mps

    def velocities(self) -> tuple[float, float, float]:
        """The velocities the drives measure (m/s): each drive's estimate from its counts
        (:mod:`hdrive_hil.model.sensing`), or the true ones with ideal sensing."""
        if self.ideal_sensing:
            return self.true_velocities()
        e1, e2, ex = self.encoders
        return e1.velocity_mps, e2.velocity_mps, ex.velocity_mps

    def sample_encoders(self) -> None:
        """The encoder readings the drives report now, into :attr:`pos_enc`.

        With drive-realistic sensing the drives answer with their latest sample (taken at
        their own rate while the plant advances); ideal sensing reads the scales at once.
        """
        enc = self.pos_enc
        e1, e2, ex = self.encoders
        if self.ideal_sensing:
            plant = self.plant
            e1.read(plant.y1_m)
            e2.read(plant.y2_m)
            ex.read(plant.x_m)
        enc[0] = e1.reading_m
        enc[1] = e2.reading_m
        enc[2] = ex.reading_m

    def sync_offset_s(self) -> float:
        """One draw of the sampling instant's offset from the SYNC-locked grid, s."""
        jitter = self.sync_jitter_s
        return self._rng_sync.gauss(0.0, jitter) if jitter > 0.0 else 0.0

    def latch_encoders(self, ahead_s: float) -> None:
        """The drives latch their scales for a SYNC (the Setpoint), into :attr:`pos_enc`: the
        plant's positions ``ahead_s`` after its present state (negative: before), extrapolated
        with its velocities.

        Real time only: the plant runs on the wall clock in steps and is caught up when the
        mock gets to run, so its present state is wherever the last pass left it.  A drive in
        cyclic synchronous operation samples its inputs on its SYNC-locked clock (CiA 402), so
        the answer's position is that of the instant the caller gives (the drives' SYNC PLL's:
        :mod:`firmware_mock.sync_pll`), not of the mock's scheduling: the latest sample of the
        drives' own grid would put up to a sample period of timing jitter into the position,
        which no drive has (docs/sensing.md).  The extrapolation's error is
        ``a ahead_s^2 / 2``.  The velocity stays the drives' estimate on their own grid.
        """
        plant = self.plant
        e1, e2, ex = self.encoders
        enc = self.pos_enc
        enc[0] = e1.read(plant.y1_m + plant.v_y1_mps * ahead_s)
        enc[1] = e2.read(plant.y2_m + plant.v_y2_mps * ahead_s)
        enc[2] = ex.read(plant.x_m + plant.v_x_mps * ahead_s)

    def _sample(self) -> None:
        """One sample of the drives' encoders and estimators at the present plant state, or
        with ``sync_jitter_s`` at an instant drawn about it (extrapolated with the plant's
        velocities): the estimates are computed from the jittered samples, as a drive's are."""
        plant = self.plant
        e1, e2, ex = self.encoders
        if self.sync_jitter_s > 0.0:
            dt = self.sync_offset_s()
            e1.sample(plant.y1_m + plant.v_y1_mps * dt)
            e2.sample(plant.y2_m + plant.v_y2_mps * dt)
            ex.sample(plant.x_m + plant.v_x_mps * dt)
            return
        e1.sample(plant.y1_m)
        e2.sample(plant.y2_m)
        ex.sample(plant.x_m)

    def boot(self) -> None:
        """Finish the drives' self test and announce them (BOOTUP heartbeat, first Status)."""
        for drive in self.drives:
            drive.boot()
        plant = self.plant
        for enc, pos in zip(self.encoders, (plant.y1_m, plant.y2_m, plant.x_m), strict=True):
            enc.reset(pos)
        self.sample_encoders()
        self.reports.heartbeats(NodeState.BOOTUP)
        for k in range(3):
            self.reports.status(k, self.drives[k])
            self.reports.home(k, self.home_sensors[k])

    # -- the plant and the tick ---------------------------------------------------------------
    def advance(self, n_steps: int) -> None:
        """Run ``n_steps`` plant steps with the drives' current loops, sampling the encoders at
        the drives' rate and ticking on the way."""
        plant = self.plant
        d1, d2, dx = self.drives
        emulations = self._emulations
        ideal = self.ideal_sensing
        pos, vel = self.pos_enc, self.velocities
        while n_steps > 0:
            k = min(n_steps, self.steps_to_tick)
            if not ideal:
                k = min(k, self.steps_to_sample)
            # the drives' own loops act on what they measure
            self.sample_encoders()
            v1, v2, vx = vel()
            refs = (
                d1.reference_a(pos[0], v1),
                d2.reference_a(pos[1], v2),
                dx.reference_a(pos[2], vx),
            )
            run_steps(emulations, refs, k, plant, self._hand_current_a)
            self.steps_done += k
            n_steps -= k
            self.steps_to_tick -= k
            if not ideal:
                self.steps_to_sample -= k
                if self.steps_to_sample == 0:
                    self.steps_to_sample = self.steps_per_sample
                    self._sample()
            if self.steps_to_tick == 0:
                self.steps_to_tick = self.steps_per_cycle
                self.tick()

    def tick(self) -> None:
        """Work at the end of every cycle of plant time (see the module docstring)."""
        stats = self.stats
        stats.cycles += 1
        cycle = stats.cycles
        plant = self.plant
        t_s = self.t_s()
        if self.faults.active:
            for event in self.faults.due(t_s + 1e-9):
                self.fire(event)
        self.sample_encoders()
        changed = [False, False, False]
        vel = self.velocities()
        true_vel = self.true_velocities()
        cycle_s = self.timing.cycle_s
        for k, drive in enumerate(self.drives):
            if drive.supervise(self.pos_enc[k]):
                changed[k] = True
            if drive.quick_stop_progress(vel[k], cycle_s):
                changed[k] = True
        y1, y2 = self.drives[0], self.drives[1]
        skew = abs(self.pos_enc[0] - self.pos_enc[1])
        y1.skew_warning = y2.skew_warning = skew > 0.8 * self.skew_limit_m
        if (y1.armed or y2.armed) and skew_exceeded(
            self.pos_enc[0], self.pos_enc[1], self.skew_limit_m
        ):
            changed[0] |= y1.trip(FaultCode.SKEW)
            changed[1] |= y2.trip(FaultCode.SKEW)
        reports = self.reports
        if self._hand is not None:
            k = self._hand_axis
            if not self._hand_forced and any(d.powered for d in self.drives):
                # nobody's hand is on a machine that drives itself: with another drive
                # powered (calibrate's back-EMF steps) the translator moves with the machine;
                # but --hand-x pushes X while the gantry's drives hold it
                self._hand_current_a[k] = 0.0
            else:
                pos = (plant.y1_m, plant.y2_m, plant.x_m)[k]
                self._hand_current_a[k] = self._hand.equivalent_current_a(t_s, pos, true_vel[k])
        if self._sampler is not None:
            k = self._hand_axis
            pos = (plant.y1_m, plant.y2_m, plant.x_m)[k]
            u_ab, u_bc = self._sampler.sample(pos, true_vel[k])
            reports.bemf(k, self.pos_enc[k], u_ab, u_bc)
        reports.truth(plant, cycle)
        status_due = cycle % self.status_every == 0
        for k in range(3):
            if status_due or changed[k]:
                reports.status(k, self.drives[k])
        home_due = cycle % self.home_every == 0
        for k, (sensor, pos) in enumerate(
            zip(self.home_sensors, (plant.y1_m, plant.y2_m, plant.x_m), strict=True)
        ):
            if sensor.update(pos) or home_due:
                reports.home(k, sensor)
        if cycle % self.heartbeat_every == 0:
            reports.heartbeats(self.node_state)
        self.stop_monitor.tick(t_s, self.drives, plant)

    def run_out(self) -> int:
        """Lockstep: advance the plant cycle by cycle while a drive runs a fault reaction
        (a quick stop after a lost connection), since no setpoint will advance it; the
        reaction ends within the drives' quick-stop timeout.  Returns the cycles run."""
        cycles = 0
        limit = round(self.drives[0].config.quick_stop_timeout_s / self.timing.cycle_s) + 2
        while cycles < limit and any(d.reacting for d in self.drives):
            self.advance(self.steps_per_cycle)
            cycles += 1
        return cycles

    # -- modes ----------------------------------------------------------------------------------
    def set_mode(self, mode: int) -> None:
        """Apply ``Setpoint.Mode``: back-EMF measurement on one drive, or current mode."""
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
            self._hand_forced = False
            return
        hand_cfg = self.bemf_config
        self._hand_forced = False
        if axis == AXIS_INDEX["X"] and self.hand_x is not None:
            hand_cfg, self._hand_forced = self.hand_x, True
        m = self.machine
        motor = m.motors[axis]
        plant = self.plant
        start = (plant.y1_m, plant.y2_m, plant.x_m)[axis]
        lo, hi = m.travel_m[axis]
        reach = hand_cfg.amplitude_pitches * motor.pole_pitch_m
        center = _clamp(start, lo + reach, hi - reach) if hi - lo > 2 * reach else 0.5 * (lo + hi)
        motion = HandMotion(center, motor.pole_pitch_m, start, self.t_s(), self._rng_hand, hand_cfg)
        self._hand = Hand(motion, m.axis_mass_kg(axis), motor.k_f_n_per_a, hand_cfg)
        self._hand_axis = axis
        self._sampler = BemfSampler(motor, self._rng_adc, self.bemf_config)

    # -- faults ---------------------------------------------------------------------------------
    def trip_all(self, code: FaultCode) -> None:
        """Fault every drive with ``code``; a Status of each one that changed."""
        for k, drive in enumerate(self.drives):
            if drive.trip(code):
                self.reports.status(k, drive)

    def fire(self, event: TimedEvent) -> None:
        """One timed fault of the ``--faults`` plan."""
        item = event.item
        self.stats.faults[event.kind] = self.stats.faults.get(event.kind, 0) + 1
        if event.kind == "crash":
            self.crashed = self.sender.silent = True
            for drive in self.drives:  # a crashed controller's power stage is off
                drive.trip(FaultCode.INTERNAL)
        elif event.kind == "encoder-jump":
            self.drives[AXIS_INDEX[item.axis]].encoder_offset_m += item.jump_m
        elif event.kind == "drive-fault":
            k = AXIS_INDEX[item.axis]
            if self.drives[k].trip(item.code):
                self.reports.status(k, self.drives[k])
        elif event.kind == "bus-down":
            self.set_bus(up=False)
        elif event.kind == "bus-up":
            self.set_bus(up=True)

    def set_bus(self, *, up: bool) -> None:
        """Take the bus down or up (socketcan: the interface; otherwise: go silent)."""
        transport = self.transport
        if transport.interface == "socketcan":
            state = "up" if up else "down"
            try:
                subprocess.run(
                    ["ip", "link", "set", transport.channel, state],
                    check=True,
                    capture_output=True,
                    timeout=2.0,
                )
            except (OSError, subprocess.SubprocessError) as err:
                print(
                    f"firmware_mock: bus-{state}: ip link set {transport.channel} {state} "
                    f"failed ({err}); emulating it by going silent",
                    file=sys.stderr,
                )
        self.bus_down = not up
        self.sender.silent = self.crashed or self.bus_down
