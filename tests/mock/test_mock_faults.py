"""The ``--faults`` grammar and the injector, in-process; the CLI's one-line errors."""

from __future__ import annotations

import math

import pytest
from click.testing import CliRunner

from firmware_mock.faults import FaultInjector, FaultSpecError, parse_faults
from hdrive_hil.cli import cli
from hdrive_hil.protocol.enums import FaultCode

CODES = {c.name: int(c) for c in FaultCode}


def parse(spec: str):
    return parse_faults(spec, CODES)


def test_every_documented_example_parses() -> None:
    plan = parse(
        "drop:p=0.01, drop:burst=20@t=0.5; delay:ms=3,corrupt-crc:p=0.05;"
        "repeat-counter:p=0.02;crash:t=2.0;encoder-jump:axis=X,um=500,t=1;"
        "drive-fault:axis=Y1,code=OVERCURRENT,t=1;bus-down:t=1"
    )
    kinds = [i.kind for i in plan.items]
    assert kinds == [
        "drop",
        "drop",
        "delay",
        "corrupt-crc",
        "repeat-counter",
        "crash",
        "encoder-jump",
        "drive-fault",
        "bus-down",
    ]
    drop, burst, delay, corrupt, repeat, crash, jump, fault, down = plan.items
    assert drop.p == 0.01 and drop.burst == 0 and drop.direction == "both"
    assert burst.burst == 20 and burst.t_s == 0.5
    assert delay.delay_s == pytest.approx(0.003) and delay.p == 1.0
    assert corrupt.p == 0.05 and repeat.p == 0.02 and crash.t_s == 2.0
    assert jump.axis == "X" and jump.jump_m == pytest.approx(500e-6) and jump.t_s == 1.0
    assert fault.axis == "Y1" and fault.code == FaultCode.OVERCURRENT
    assert down.t_s == 1.0 and math.isinf(down.for_s)


def test_blank_spec_is_no_faults() -> None:
    assert not parse("") and not parse("  ") and not parse_faults(None, CODES)


def test_codes_by_number_and_case_insensitive() -> None:
    plan = parse("DRIVE-FAULT:AXIS=y2,CODE=4,t=0;bus-down:t=1,for=0.5;drop:p=1,dir=rx")
    assert plan.items[0].code == 4 and plan.items[0].axis == "Y2"
    assert plan.items[1].for_s == 0.5
    assert plan.items[2].direction == "rx"


@pytest.mark.parametrize(
    ("spec", "names"),
    [
        ("explode:t=1", ("explode", "unknown kind")),
        ("drop:q=1", ("drop:q=1", "unknown key 'q'")),
        ("drop:p=2", ("drop:p=2", "[0, 1]")),
        ("drop:p=abc", ("drop:p=abc", "not a number")),
        ("drop", ("drop", "p=P or burst")),
        ("drop:p=0.1,burst=3", ("give p or burst",)),
        ("drop:burst=2.5@t=1", ("whole number",)),
        ("drop:burst=3@x=1", ("N@t=T",)),
        ("delay:p=0.5", ("delay:p=0.5", "missing ms")),
        ("delay:ms=-1", ("ms must be >= 0",)),
        ("crash", ("crash", "missing t")),
        ("encoder-jump:axis=Z,um=5,t=1", ("unknown axis 'Z'",)),
        ("drive-fault:axis=X,code=MELTDOWN,t=1", ("unknown fault code 'MELTDOWN'",)),
        ("drive-fault:axis=X,code=NONE,t=1", ("NONE is not a fault",)),
        ("bus-down:t=1,for=0", ("for must be > 0",)),
        ("crash:t=1,t=2", ("given twice",)),
        ("delay:ms=nan", ("not finite",)),
        ("drop:p=0.1,crash", ("'crash'", "missing t")),
    ],
)
def test_bad_items_are_named(spec: str, names: tuple[str, ...]) -> None:
    with pytest.raises(FaultSpecError) as err:
        parse(f"delay:ms=1;{spec}")
    message = str(err.value)
    assert "\n" not in message
    for name in names:
        assert name in message


def test_random_decisions_repeat_with_the_seed() -> None:
    plan = parse("drop:p=0.3;corrupt-crc:p=0.2;delay:ms=2,p=0.5")

    def run(seed: int) -> list[tuple[bool, float, bool, bool]]:
        injector = FaultInjector(plan, seed)
        out = []
        for _ in range(200):
            d = injector.tx(1.0, True)
            out.append((d.drop, d.delay_s, d.corrupt_crc, d.repeat_counter))
        return out

    first = run(5)
    assert first == run(5) and first != run(6)
    drops = sum(d[0] for d in first)
    assert 30 < drops < 90  # p = 0.3 of 200


def test_burst_drops_exactly_n_frames_from_its_time() -> None:
    injector = FaultInjector(parse("drop:burst=5@t=0.5"), 0)
    assert not any(injector.drop_rx(0.4) or injector.tx(0.4, True).drop for _ in range(10))
    dropped = [injector.drop_rx(0.6) for _ in range(8)]
    assert dropped == [True] * 5 + [False] * 3
    assert injector.counts["drop_rx"] == 5


def test_direction_and_start_time() -> None:
    injector = FaultInjector(parse("drop:p=1,dir=tx,t=1"), 0)
    assert not injector.drop_rx(2.0)
    assert not injector.tx(0.5, False).drop
    assert injector.tx(1.5, False).drop


def test_timed_events_come_in_time_order_once() -> None:
    injector = FaultInjector(
        parse("bus-down:t=0.5,for=0.25;crash:t=2;encoder-jump:axis=X,um=1,t=0.1"), 0
    )
    assert [e.kind for e in injector.due(0.05)] == []
    assert [e.kind for e in injector.due(1.0)] == ["encoder-jump", "bus-down", "bus-up"]
    assert [e.kind for e in injector.due(1.0)] == []
    assert [e.kind for e in injector.due(5.0)] == ["crash"]


def test_cli_bad_spec_is_one_line_exit_2() -> None:
    result = CliRunner().invoke(
        cli, ["mock", "--interface", "loopback", "--channel", "unused", "--faults", "drop:q=1"]
    )
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "drop:q=1" in lines[0] and lines[0].startswith("hdrive-hil: error")


@pytest.mark.parametrize("option", ["--plant-params", "--params"])
def test_cli_bad_params_file_is_one_line_exit_2(tmp_path, option: str) -> None:
    bad = tmp_path / "p.toml"
    bad.write_text("[masses]\n")
    result = CliRunner().invoke(
        cli, ["mock", "--interface", "loopback", "--channel", "unused", option, str(bad)]
    )
    assert result.exit_code == 2
    errors = [line for line in result.output.strip().splitlines() if "error" in line]
    assert (len(errors) == 1 and "masses" in errors[0]) or str(bad) in errors[0], result.output
    if option == "--params":  # the alias works too, with a note
        assert "--params is an alias of --plant-params" in result.output


def test_cli_both_names_of_the_plant_file_together_are_refused(tmp_path) -> None:
    args = ["--params", str(tmp_path / "a.toml"), "--plant-params", str(tmp_path / "b.toml")]
    result = CliRunner().invoke(cli, ["mock", "-i", "loopback", "-c", "unused", *args])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        "hdrive-hil: error: --params is an alias of --plant-params: give only one of them"
    ]


def test_help_names_the_plant_file_and_its_alias() -> None:
    result = CliRunner().invoke(cli, ["mock", "--help"])
    assert result.exit_code == 0
    assert "--plant-params" in result.output and "Alias of --plant-params" in result.output
