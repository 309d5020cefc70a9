"""``hdrive-hil bus-budget``: worst-case CAN bus load of the protocol at a control rate."""

from __future__ import annotations

import json

import click

from hdrive_hil.cli._common import (
    EXIT_FAILED,
    FiniteFloat,
    UserError,
    config_option,
    dbc_option,
    example,
    user_errors,
)

#: Highest nominal (arbitration) bit rate of CAN and CAN FD (ISO 11898-1/-2).
MAX_NOMINAL_BITRATE = 1_000_000
#: Highest CAN FD data-phase bit rate of ISO 11898-2 transceivers (SIC, CiA 601-4).
MAX_DATA_BITRATE = 8_000_000


@click.command(
    "bus-budget",
    epilog=example(
        "hdrive-hil bus-budget --rate 1000 --json",
        "hdrive-hil bus-budget --rate 2000 --fd --data-bitrate 5000000",
    ),
)
@config_option
@click.option(
    "--rate",
    "rate_hz",
    type=FiniteFloat(min=0, min_open=True),
    default=1000.0,
    show_default=True,
    help="Control-loop rate in Hz.",
)
@click.option(
    "--bitrate",
    type=click.IntRange(min=1, max=MAX_NOMINAL_BITRATE),
    default=1_000_000,
    show_default=True,
    help="Nominal (arbitration) bit rate in bit/s, at most 1 Mbit/s.",
)
@click.option("--fd", is_flag=True, help="CAN FD frames with bit-rate switch.")
@click.option(
    "--data-bitrate",
    type=click.IntRange(min=1, max=MAX_DATA_BITRATE),
    default=5_000_000,
    show_default=True,
    help="CAN FD data-phase bit rate in bit/s: from --bitrate up to 8 Mbit/s.",
)
@dbc_option
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def bus_budget(
    rate_hz: float, bitrate: int, fd: bool, data_bitrate: int, dbc_path: str | None, as_json: bool
) -> None:
    """Worst-case (bit-stuffed) bus load of the cyclic traffic at RATE.

    Status and heartbeat frames are averaged into the cycle; back-EMF
    measurement frames and emulator-only truth frames are reported separately,
    since a real bus in operation never carries them.  Exits with status 1 when
    the operational load exceeds 100 %.
    """
    from hdrive_hil.protocol.budget import bus_budget as compute
    from hdrive_hil.protocol.dbc import load_dbc

    if fd and data_bitrate < bitrate:
        raise click.BadParameter(
            f"{data_bitrate} bit/s is below the nominal bit rate {bitrate} bit/s "
            "(the CAN FD data phase is never slower than arbitration)",
            param_hint="'--data-bitrate'",
        )

    with user_errors():
        db = load_dbc(dbc_path)
        result = compute(db, rate_hz, bitrate, fd, data_bitrate)
    if as_json:
        click.echo(json.dumps(result.as_json(), indent=2))
    else:
        kind = (
            f"CAN FD {bitrate / 1e6:g}/{data_bitrate / 1e6:g} Mbit/s"
            if fd
            else (f"classic CAN {bitrate / 1e6:g} Mbit/s")
        )
        click.echo(f"bus budget at {rate_hz:g} Hz, {kind} (worst case, bit-stuffed)")
        click.echo(f"{'message':<18}{'id':>7}{'frames/cycle':>14}{'us/frame':>10}{'share':>8}")
        period = 1.0 / rate_hz
        for m in result.messages:
            share = m.frames_per_cycle * m.time_worst_s / period
            click.echo(
                f"{m.name:<18}{m.frame_id:>#7x}{m.frames_per_cycle:>14.3f}"
                f"{m.time_worst_s * 1e6:>10.1f}{share:>8.1%}  {m.traffic}"
            )
        click.echo(
            f"operational: {result.frames_per_cycle:.3f} frames/cycle, "
            f"{result.bits_per_cycle_worst:.1f} bit times/cycle, "
            f"load {result.load_worst_case:.1%} (unstuffed {result.load_unstuffed:.1%})"
        )
        click.echo(
            f"  + back-EMF measurement ({', '.join(result.measurement.messages)}): "
            f"+{result.measurement.load_worst_case:.1%}"
        )
        click.echo(
            f"  + emulator-only truth ({', '.join(result.emulator_only.messages)}): "
            f"+{result.emulator_only.load_worst_case:.1%}"
        )
        if result.event_messages:
            events = ", ".join(result.event_messages)
            click.echo(f"  event-driven, not in the cyclic load: {events}")
    if result.load_worst_case > 1.0:
        error = UserError(
            f"bus overloaded: worst-case load {result.load_worst_case:.1%} at {rate_hz:g} Hz"
        )
        error.exit_code = EXIT_FAILED  # a valid question with a bad answer, not a usage error
        raise error
