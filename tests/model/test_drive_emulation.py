"""The drive emulation every run sees between controller and plant (hdrive_hil.model.drive)."""

from __future__ import annotations

import math

import pytest

from hdrive_hil.model.drive import DriveEmulation, DriveLimits, run_steps

DT = 1e-4


def axis(**overrides: float) -> DriveEmulation:
    values = dict(current_limit_a=4.0, travel_min_m=0.0, travel_max_m=0.6)
    values.update(overrides)
    return DriveEmulation(DriveLimits(**values))  # type: ignore[arg-type]


def first_order(i_ref: float, t_s: float, f_hz: float = 1500.0) -> float:
    """i(t) = i_ref (1 - exp(-2 pi f t)), the continuous law the loop must sample exactly."""
    return i_ref * (1.0 - math.exp(-2.0 * math.pi * f_hz * t_s))


def test_step_response_samples_the_continuous_first_order_law() -> None:
    drive = axis()
    seen = [drive.step(1.5) for _ in range(40)]
    assert seen == pytest.approx([first_order(1.5, (k + 1) * DT) for k in range(40)], rel=1e-12)
    # 63 % after one time constant, 1 / (2 pi 1500) = 106 us: between steps 1 and 2
    assert seen[0] < 1.5 * (1 - math.exp(-1)) < seen[1]


def test_n_steps_at_once_equal_n_single_steps() -> None:
    one, many = axis(), axis()
    for _ in range(7):
        one.step(-2.0)
    assert many.step(-2.0, 7) == pytest.approx(one.current_a, rel=1e-14)
    assert many.current_a == pytest.approx(first_order(-2.0, 7 * DT), rel=1e-12)


def test_bandwidth_and_step_are_the_configured_ones() -> None:
    slow = axis(bandwidth_hz=300.0, dt_s=5e-5)
    seen = [slow.step(1.0) for _ in range(5)]
    assert seen == pytest.approx([first_order(1.0, (k + 1) * 5e-5, 300.0) for k in range(5)])


@pytest.mark.parametrize(("command", "expected"), [(6.0, 4.0), (-9.0, -4.0), (3.9, 3.9), (0, 0)])
def test_reference_saturates_at_the_current_limit(command: float, expected: float) -> None:
    drive = axis()
    assert drive.reference_a(command, 0.3) == expected
    assert drive.saturates(command) is (abs(command) > 4.0)


def test_current_never_exceeds_the_limit_and_settles_on_it() -> None:
    drive = axis()
    ref = drive.reference_a(100.0, 0.3)
    seen = [drive.step(ref) for _ in range(200)]
    assert max(seen) <= 4.0
    assert seen[-1] == pytest.approx(4.0, abs=1e-9)


def test_travel_limit_refuses_current_further_out_only() -> None:
    drive = axis()
    assert drive.reference_a(2.0, 0.6001) == 0.0  # beyond max, pushing out
    assert drive.reference_a(-2.0, 0.6001) == -2.0  # back in
    assert drive.reference_a(-2.0, -0.0001) == 0.0  # beyond min, pushing out
    assert drive.reference_a(2.0, -0.0001) == 2.0
    assert drive.beyond_travel_m(0.605) == pytest.approx(0.005)
    assert drive.beyond_travel_m(0.3) < 0


def test_encoder_floors_to_one_micrometre_with_offset() -> None:
    drive = axis()
    assert drive.encoder_counts(0.1234567) == 123456
    assert drive.encoder_counts(-1e-7) == -1
    assert drive.encoder_m(0.0000019) == pytest.approx(1e-6)
    drive.encoder_offset_m = 250e-6
    assert drive.encoder_counts(0.1) == 100250


def test_run_steps_feeds_the_plant_the_loops_currents_each_step() -> None:
    drives = (axis(), axis(), axis())
    seen: list[tuple[float, float, float]] = []
    run_steps(drives, (1.0, -2.0, 0.5), 5, lambda a, b, c: seen.append((a, b, c)), (0.0, 0.0, 0.1))
    for k, (a, b, c) in enumerate(seen):
        t = (k + 1) * DT
        assert a == pytest.approx(first_order(1.0, t), rel=1e-12)
        assert b == pytest.approx(first_order(-2.0, t), rel=1e-12)
        assert c == pytest.approx(first_order(0.5, t) + 0.1, rel=1e-12)  # extra current added
    # the loop state excludes the extra current
    assert drives[2].current_a == pytest.approx(first_order(0.5, 5 * DT), rel=1e-12)


@pytest.mark.parametrize("backend", ["python", "c"])
def test_run_steps_in_the_plant_loop_equals_the_step_by_step_loop(backend: str) -> None:
    """The drives' current loop run inside the plant's own loop (``advance_lagged``, C when
    compiled) and the step-by-step loop of :func:`run_steps` give the same currents and plant
    states, bit for bit: one recurrence, two speeds."""
    from hdrive_hil.model.dynamics import rest_state
    from hdrive_hil.model.integrate import FixedStepPlant
    from hdrive_hil.model.params import load_params

    params = load_params(None)
    if backend == "c":
        fast = FixedStepPlant(params, 1e-4, rest_state(params, 0.1, 0.2))
        if getattr(fast, "backend", "python") != "c":
            pytest.skip("the C plant is not built here")
    else:
        fast = FixedStepPlant(params, 1e-4, rest_state(params, 0.1, 0.2), backend="python")
    slow = FixedStepPlant(params, 1e-4, rest_state(params, 0.1, 0.2), backend="python")
    lim = DriveLimits(4.0, -1.0, 1.0, dt_s=1e-4)
    a = [DriveEmulation(lim) for _ in range(3)]
    b = [DriveEmulation(lim) for _ in range(3)]
    for refs in [(1.0, -0.5, 2.0), (4.0, 4.0, -4.0), (0.0, 0.3, 0.0)]:
        run_steps(a, refs, 10, fast, (0.0, 0.0, 0.01))
        run_steps(b, refs, 10, slow.step, (0.0, 0.0, 0.01))
        assert [d.current_a for d in a] == [d.current_a for d in b]
        assert list(fast.state) == list(slow.state)
