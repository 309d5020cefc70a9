"""A stop asked for by a signal ends the run at a cycle boundary: the drives are safe-stopped,
RunInterruptedError carries the partial result, and every frame taken off the bus is in the
frame log (a KeyboardInterrupt raised between a receive and its log entry lost one)."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import can
import pytest

from hdrive_hil.control.moves import load_move
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.control.strategies import Measurement
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.interrupt import StopRequest, stop_on_signals
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.loop.runner import HOLD_CYCLES, LoopOptions, RunInterruptedError, run_move
from hdrive_hil.model.params import load_params
from hdrive_hil.protocol import Control, load_protocol

REPO = Path(__file__).resolve().parents[2]
STOP_AT = 120


def test_a_stop_request_ends_the_run_at_a_cycle_boundary(tmp_path: Path) -> None:
    params = load_params(None)
    proto = load_protocol()
    plan = load_move(REPO / "moves" / "y_x50.toml", params).plan(0.001, settle_s=0.2)
    strategy = make_strategy("observer")
    stop = StopRequest()
    update = strategy.update

    def update_then_stop(j: int, meas: Measurement) -> tuple[float, float, float]:
        if j == HOLD_CYCLES + STOP_AT:  # the strategy's cycles count the hold first
            stop.set(signal.SIGTERM)
        return update(j, meas)

    strategy.update = update_then_stop  # type: ignore[method-assign]
    log = tmp_path / "run.asc"
    start = (float(plan.pos_m[0, 0]), float(plan.pos_m[2, 0]))
    with (
        open_machine("mock", start_m=start) as machine,
        HostLink.open(machine.interface, machine.channel, proto=proto, log_path=log) as link,
    ):
        with pytest.raises(RunInterruptedError) as caught:
            run_move(link, strategy, plan, params, LoopOptions(lockstep=True, stop=stop))
        transport = link.transport
    received = transport.stats.received  # after the link closed: its last reads included
    result = caught.value.result  # type: ignore[attr-defined]
    assert result.record["reason"] == "interrupted"
    assert not result.completed
    assert result.rows.n == STOP_AT + 1  # the cycle that saw the request was not started
    frames = list(can.LogReader(str(log)))
    assert sum(1 for m in frames if m.is_rx) == received
    setpoints = [
        proto.decode(m.arbitration_id, bytes(m.data))
        for m in frames
        if not m.is_rx and m.arbitration_id == proto.codec("Setpoint").frame_id
    ]
    last = setpoints[-1]
    assert last["Control"] == Control.DISABLE
    assert all(last[f"Current{ax}"] == 0 for ax in ("Y1", "Y2", "X"))


def test_stop_on_signals_first_sets_second_raises_then_restores() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with stop_on_signals() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.requested and stop.signum == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) is before


def test_an_ignored_signal_stays_ignored() -> None:
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with stop_on_signals() as stop:
            os.kill(os.getpid(), signal.SIGINT)
            assert not stop.requested
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)
