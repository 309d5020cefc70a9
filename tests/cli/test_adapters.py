"""hdrive-hil's commands on a USB-CAN adapter: python-can's slcan backend on a stand-in
adapter (a pseudo-terminal speaking Lawicel), bridged to the in-process mock drives.

The run is the same loop as ``simulate`` (lockstep), so its record must equal simulate's; the
bus-state, unplug and round-trip checks are driven by the stand-in, never by the clock of a
loaded machine (the slow adapter is 5 ms slow against a 0.8 ms budget).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest
from click.testing import CliRunner, Result

from firmware_mock.inprocess import InProcessMock
from hdrive_hil.cli import cli
from hdrive_hil.testing.slcan_stub import SlcanStub, parse_frame
from hdrive_hil.transport import open_transport

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("serial") is None, reason="python-can's slcan needs pyserial"
)

SETPOINT_ID = 0x010
DISABLE = 2
FAST = ["--bus-option", "sleep_after_open=0"]


@pytest.fixture
def short_move(tmp_path: Path) -> Path:
    """2 cm of Y: a few hundred cycles."""
    path = tmp_path / "short.toml"
    path.write_text("[[waypoint]]\nx = 0.0\ny = 0.02\n")
    return path


@pytest.fixture
def drives() -> Iterator[Callable[..., SlcanStub]]:
    """``drives(delay_s=0)``: the in-process mock drives behind a stand-in slcan adapter."""
    with InProcessMock() as mock, open_transport("virtual", mock.channel) as bus:
        stubs: list[SlcanStub] = []

        def make(delay_s: float = 0.0) -> SlcanStub:
            stub = SlcanStub(delay_s=delay_s)
            stub.bridge(bus)
            stubs.append(stub)
            return stub

        try:
            yield make
        finally:
            for stub in stubs:
                stub.close()


def invoke(*args: str | Path) -> Result:
    return CliRunner().invoke(cli, [str(a) for a in args])


def error_lines(res: Result) -> list[str]:
    return [line for line in res.stderr.splitlines() if line.startswith("hdrive-hil:")]


def after_setpoints(stub: SlcanStub, n: int, action: Callable[[], None]) -> None:
    """Do ``action`` once the host has sent ``n`` Setpoints through the adapter."""
    forward = stub.on_frame
    seen = [0]

    def on_frame(msg: can.Message) -> None:
        forward(msg)
        if msg.arbitration_id == SETPOINT_ID:
            seen[0] += 1
            if seen[0] == n:
                action()

    stub.on_frame = on_frame


def sent_setpoints(stub: SlcanStub) -> list[bytes]:
    """The Setpoints the host sent, once the adapter handled its close (``C``, the last)."""
    assert stub.wait_for(lambda: stub.commands[-1:] == ["C"])
    frames = [parse_frame(c) for c in stub.commands if c[:1] == "t"]
    return [bytes(m.data) for m in frames if m is not None and m.arbitration_id == SETPOINT_ID]


def test_run_over_slcan_is_the_simulated_run(
    drives: Callable[..., SlcanStub], short_move: Path
) -> None:
    from hdrive_hil import simulate

    stub = drives()
    res = invoke(
        "run", "-i", "slcan", "-c", stub.path, "--arm", "--lockstep", "--bitrate", "1000000",
        *FAST, "--move", short_move, "--strategy", "independent", "--json",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert stub.bitrate == 1_000_000 and stub.commands[:4] == ["C", "S8", "", "O"]
    import json

    record = json.loads(res.stdout)
    expected = simulate(short_move, "independent").record
    assert record["completed"] and record["cycles"] == expected["cycles"] > 100
    for key in ("rms_tracking_error_m", "max_current_a", "peak_skew_m", "frames_lost"):
        assert record[key] == expected[key], key
    # the safe stop: zero current and DISABLE are the last setpoints through the adapter
    last = sent_setpoints(stub)[-3:]
    assert [data[1] >> 4 for data in last] == [DISABLE] * 3
    assert all(data[2:] == bytes(6) or data[2] & 0xC0 == 0 for data in last)


def test_run_needs_arm_on_an_adapter(short_move: Path) -> None:
    res = invoke("run", "-i", "slcan", "-c", "/dev/ttyACM0", "--move", short_move)
    assert res.exit_code == 2
    assert error_lines(res) == [
        "hdrive-hil: error: not armed: this would enable the drives Y1, Y2, X and run "
        f"{short_move} with observer on slcan /dev/ttyACM0 (a python-can hardware adapter); "
        "give --arm to do it"
    ]


def test_slow_adapter_is_refused_naming_the_round_trip(
    drives: Callable[..., SlcanStub], short_move: Path
) -> None:
    stub = drives(delay_s=0.005)
    res = invoke(
        "run", "-i", "slcan", "-c", stub.path, "--arm", "--no-rt", "--rate", "1000", *FAST,
        "--move", short_move,
    )  # fmt: skip
    assert res.exit_code == 2, res.output
    (line,) = error_lines(res)
    prefix = f"hdrive-hil: error: the round trip on slcan {stub.path} is "
    assert line.startswith(prefix), line
    rtt_ms = float(line[len(prefix) :].split()[0])
    assert rtt_ms >= 5.0
    assert "longer than the 0.80 ms a 1000 Hz cycle leaves for the answers: at most " in line
    assert line.endswith(" Hz fits (--rate)")
    fits_hz = int(line.split("at most ")[1].split()[0])
    # the 0.8 ms budget over the round trip, floored; the line prints the round trip to
    # 0.01 ms, which moves 800 / rtt by up to 800 * 0.005 / rtt^2 (CI: 131 Hz beside 6.06 ms)
    assert abs(fits_hz - 800 / rtt_ms) <= 1 + 800 * 0.005 / rtt_ms**2
    # refused before enabling: every setpoint was a zero-current NONE
    assert sent_setpoints(stub) and all(d[1] >> 4 in (0, DISABLE) for d in sent_setpoints(stub))


def test_identify_on_a_slow_adapter_is_refused_as_run_is(
    drives: Callable[..., SlcanStub],
) -> None:
    """identify jogs through the same loop: its cycle must hold the adapter's round trip."""
    stub = drives(delay_s=0.005)
    res = invoke("identify", "-i", "slcan", "-c", stub.path, "--arm", "--no-rt", "--axis", "x")
    assert res.exit_code == 2, res.output
    (line,) = error_lines(res)
    assert line.startswith(f"hdrive-hil: error: the round trip on slcan {stub.path} is "), line
    assert "a 1000 Hz cycle leaves for the answers" in line
    assert sent_setpoints(stub) and all(d[1] >> 4 in (0, DISABLE) for d in sent_setpoints(stub))


@pytest.mark.parametrize(
    ("event", "expected"),
    [
        ("bus-off", "is bus-off (it stopped sending: wiring, termination, bit rate?)"),
        ("error-passive", "is error-passive (many bus errors: wiring, termination, bit rate?)"),
        ("unplug", "(unplugged?): "),  # its next read or write fails
    ],
)
def test_bus_failure_mid_run_is_one_line_and_a_safe_stop(
    drives: Callable[..., SlcanStub], short_move: Path, event: str, expected: str
) -> None:
    stub = drives()
    actions = {
        "bus-off": lambda: stub.report_state("b"),
        "error-passive": lambda: stub.report_state("p"),
        "unplug": stub.unplug,
    }
    after_setpoints(stub, 150, actions[event])
    res = invoke(
        "run", "-i", "slcan", "-c", stub.path, "--arm", "--lockstep", *FAST, "--move",
        short_move, "--strategy", "independent",
    )  # fmt: skip
    assert res.exit_code == 3, res.output
    (line,) = error_lines(res)
    assert line.startswith("hdrive-hil: safety stop: bus failure: "), line
    assert expected in line
    if event == "unplug":
        assert f"slcan adapter {stub.path} failed to " in line
    if event != "unplug":  # the adapter still sends: DISABLE went out last
        assert [d[1] >> 4 for d in sent_setpoints(stub)[-3:]] == [DISABLE] * 3


def test_dump_over_slcan(short_move: Path) -> None:
    with SlcanStub() as stub:
        for seq in range(3):  # Heartbeat_Y1: OPERATIONAL, sequence
            stub.send(can.Message(arbitration_id=0x702, data=bytes([5, seq]), is_extended_id=False))
        res = invoke("dump", "-i", "slcan", "-c", stub.path, *FAST, "-n", "3", "--duration", "20")
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert [line.split()[1:4] for line in lines[:3]] == [["702", "Heartbeat_Y1", "ok"]] * 3
    assert "Sequence=2" in lines[2]
    assert lines[-1].startswith("-- 3 frames: 3 accepted")


def test_config_bus_keys_reach_the_adapter(tmp_path: Path) -> None:
    with SlcanStub() as stub:
        stub.send(can.Message(arbitration_id=0x702, data=b"\x05\x00", is_extended_id=False))
        config = tmp_path / "bench.toml"
        config.write_text(
            f'[bus]\ninterface = "slcan"\nchannel = "{stub.path}"\nbitrate = 500000\n'
            "serial_baudrate = 921600\n[bus.options]\nsleep_after_open = 0\n"
        )
        assert invoke("config", "check", config).exit_code == 0
        res = invoke("dump", "--config", config, "-n", "1", "--duration", "20")
        assert res.exit_code == 0, res.output
        assert stub.wait_for(lambda: stub.bitrate == 500_000)


def test_config_refuses_unknown_interface(tmp_path: Path) -> None:
    config = tmp_path / "bad.toml"
    config.write_text('[bus]\ninterface = "carrier-pigeon"\nchannel = "x"\n')
    res = invoke("config", "check", config)
    assert res.exit_code == 2
    assert "bus.interface: unknown interface 'carrier-pigeon'" in res.output


def test_bad_bus_option_is_one_line() -> None:
    res = invoke("dump", "-i", "slcan", "-c", "/dev/ttyACM0", "--bus-option", "novalue")
    assert res.exit_code == 2
    assert error_lines(res) == [
        "hdrive-hil: error: --bus-option 'novalue': give KEY=VALUE (e.g. sleep_after_open=0)"
    ]


@pytest.mark.parametrize(
    "args",
    [["-i", "slcan", "-c", "/dev/ttyACM0"], ["-i", "pcan", "-c", "PCAN_USBBUS1"]],
)
def test_mock_refuses_a_hardware_bus(args: list[str]) -> None:
    res = invoke("mock", *args, "--duration", "1")
    assert res.exit_code == 2
    (line,) = error_lines(res)
    assert line.startswith(f"hdrive-hil: error: the mock refuses a hardware bus: {args[1]} ")
    assert "(a python-can hardware adapter) may reach real drives" in line


def test_mock_ignores_python_cans_configuration(monkeypatch: pytest.MonkeyPatch) -> None:
    from firmware_mock.emulator import emulated_bus

    monkeypatch.setenv("CAN_INTERFACE", "pcan")
    monkeypatch.setenv("CAN_CHANNEL", "PCAN_USBBUS1")
    backend, _channel = emulated_bus("auto", None)
    assert backend in ("loopback", "socketcan")
