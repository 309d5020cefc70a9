"""Each drive fact has one home: the bus's steps are the DBC's, the rest the parameter file's."""

from __future__ import annotations

import tomllib

import pytest

from firmware_mock.config import MockConfig
from firmware_mock.drive import DriveConfig
from hdrive_hil.loop.cycle import quantise
from hdrive_hil.model.drive import DriveLimits
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH, nominal_params
from hdrive_hil.observer.design import ObserverTuning
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.scales import current_step_a, position_step_m, velocity_step_mps


@pytest.mark.parametrize(
    ("message", "signal", "step"),
    [
        *(("Setpoint", f"Current{d}", current_step_a) for d in ("Y1", "Y2", "X")),
        *((f"Encoder_{d}", "Position", position_step_m) for d in ("Y1", "Y2", "X")),
        *((f"Encoder_{d}", "Velocity", velocity_step_mps) for d in ("Y1", "Y2", "X")),
    ],
)
def test_bus_steps_are_the_dbc_scales(message: str, signal: str, step: object) -> None:
    db = load_protocol().db
    assert db.get_message_by_name(message).get_signal_by_name(signal).scale == step()  # type: ignore[operator]


def test_the_cycle_rounds_to_the_dbc_current_step() -> None:
    step = current_step_a()
    assert step == 1e-3
    assert quantise((0.12345, -0.0004999, 3.9996), step) == (0.123, -0.0, 4.0)


def test_drive_facts_are_the_parameter_files() -> None:
    with DEFAULT_PARAMS_PATH.open("rb") as f:
        drive = {k: v["value"] for k, v in tomllib.load(f)["drive"].items()}
    params = nominal_params().drive
    assert params.current_bandwidth_hz == drive["current_bandwidth_hz"]
    assert params.encoder_resolution_m == drive["encoder_resolution_m"]
    assert params.watchdog_s == drive["watchdog_s"]
    lim = DriveLimits(current_limit_a=4.0, travel_min_m=-1.0, travel_max_m=1.0)
    assert lim.bandwidth_hz == params.current_bandwidth_hz
    assert lim.encoder_resolution_m == params.encoder_resolution_m
    mock = MockConfig()
    assert mock.current_bandwidth_hz == params.current_bandwidth_hz
    assert mock.watchdog_s == params.watchdog_s
    assert ObserverTuning().encoder_resolution_m == params.encoder_resolution_m
    assert ObserverTuning().velocity_resolution_mps == velocity_step_mps()


def test_the_encoder_counts_whole_bus_steps() -> None:
    """The drives report whole counts: the count is a whole number of the bus's position step."""
    ratio = nominal_params().drive.encoder_resolution_m / position_step_m()
    assert ratio == pytest.approx(round(ratio)) and round(ratio) >= 1


def test_mock_drive_config_is_drive_limits() -> None:
    cfg = DriveConfig(name="Y1", current_limit_a=4.0, travel_min_m=-1.0, travel_max_m=1.0,
                      k_f_n_per_a=74.4)  # fmt: skip
    assert isinstance(cfg, DriveLimits)
    assert cfg.bandwidth_hz == nominal_params().drive.current_bandwidth_hz
