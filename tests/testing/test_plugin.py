"""The ``hdrive_hil`` pytest plugin, through pytester: options, marker, the ``hil`` fixture
against a mock the plugin starts and stops, the settings rules."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.errors import HdriveError
from hdrive_hil.loop.record import RESULT_KEYS, RunRecord
from hdrive_hil.testing import HilResult, resolve_move
from hdrive_hil.testing.plugin import HilSettings, lockstep_mock


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2 :].split()[0] != "Z"


def test_options_and_marker_are_registered(pytester: pytest.Pytester) -> None:
    help_text = pytester.runpytest("--help").stdout.str()
    options = ("--hil-interface", "--hil-channel", "--hil-mock", "--hil-lockstep",
               "--hil-plant-params")  # fmt: skip
    for option in options:
        assert option in help_text
    markers = pytester.runpytest("--markers").stdout.str()
    assert "@pytest.mark.hil:" in markers


def test_a_hil_test_skips_with_the_reason_when_no_drives_are_given(
    pytester: pytest.Pytester,
) -> None:
    pytester.makepyfile(
        """
        import pytest

        @pytest.mark.hil
        def test_marked():
            raise AssertionError("must not run")

        def test_fixture(hil):
            raise AssertionError("must not run")

        def test_plain():
            pass
        """
    )
    result = pytester.runpytest("-rs", "-p", "no:cacheprovider", "--strict-markers")
    result.assert_outcomes(passed=1, skipped=2)
    result.stdout.fnmatch_lines(["*no drives to test: pass --hil-mock*"])
    result = pytester.runpytest("-rs", "-p", "no:cacheprovider", "--hil-interface", "socketcan")
    result.assert_outcomes(passed=1, skipped=2)
    result.stdout.fnmatch_lines(["*socketcan needs --hil-channel*"])


def test_hil_fixture_runs_moves_on_the_mock_and_the_mock_stops_even_after_a_failure(
    pytester: pytest.Pytester, tmp_path: Path
) -> None:
    pids = tmp_path / "pids"
    pytester.makepyfile(
        f"""
        import os, pytest
        from hdrive_hil.loop.record import RESULT_KEYS

        HARNESSES = []
        PIDS = {str(pids)!r}

        @pytest.mark.hil
        def test_run(hil, hil_bus):
            with open(PIDS, "a") as f:
                f.write(f"{{hil_bus.mock.pid}}\\n")
            r = hil.run("y_x50", strategy="independent")
            HARNESSES.append(hil)
            assert r.completed and r.reason == "completed"
            assert list(r.as_dict()) == list(RESULT_KEYS)
            assert r.strategy == "independent"
            assert r.cycles == r.as_dict()["cycles"] > 1000
            assert 1e-6 < r.peak_yaw_rad < 1e-3      # the mock's truth frames
            assert r.frames_lost == 0 and r.lateness_us["p99"] is None   # lockstep
            assert r.rows.n == r.cycles

        def test_teardown_closed_the_harness(hil_bus):
            assert HARNESSES and HARNESSES[0].link is None    # closed = safe-stopped
            assert os.path.exists(f"/proc/{{hil_bus.mock.pid}}")   # one mock, still up

        @pytest.mark.hil
        def test_failing(hil):
            r = hil.run("y_x50", strategy="observer")   # homes first: the last move ended away
            assert r.completed
            assert False, "deliberate"
        """
    )
    result = pytester.runpytest("-p", "no:cacheprovider", "--hil-mock", "--hil-lockstep")
    result.assert_outcomes(passed=2, failed=1)
    result.stdout.fnmatch_lines(["*deliberate*"])
    (pid,) = (int(line) for line in pids.read_text().split())
    assert pid != os.getpid()
    assert not _alive(pid)  # stopped at the end of the session that failed


def test_the_mock_emulates_the_plant_file_given(pytester: pytest.Pytester) -> None:
    from hdrive_hil.loop.session import RunSpec, simulate

    plant = Path(__file__).resolve().parents[1] / "data" / "plants" / "com_offset.toml"
    move = STANDARD_MOVES_DIR / "y_x90.toml"
    expected = simulate(RunSpec(move, "observer", plant_params=plant)).record["peak_yaw_rad"]
    pytester.makepyfile(
        f"""
        import pytest

        @pytest.mark.hil
        def test_run(hil, hil_bus):
            assert hil_bus.settings.plant_params == {str(plant)!r}
            assert "--plant-params" in hil_bus.mock.args
            assert hil.run({str(move)!r}, strategy="observer").peak_yaw_rad == {expected!r}
        """
    )
    result = pytester.runpytest(
        "-p", "no:cacheprovider", "--hil-mock", "--hil-lockstep", "--hil-plant-params", str(plant)
    )
    result.assert_outcomes(passed=1)


def test_settings_rules() -> None:
    assert HilSettings().no_bus_given and HilSettings().skip_reason() is not None
    assert HilSettings(mock=True).skip_reason() is None
    assert HilSettings("socketcan", "can0").skip_reason() is None
    assert "in-process" in (HilSettings("virtual", "x", mock=True).skip_reason() or "")
    # the examples' default: the mock on loopback, in lockstep; real drives as given
    assert lockstep_mock(HilSettings()) == HilSettings("loopback", None, True, True)
    vcan = HilSettings("socketcan", "vcan0", mock=True)
    assert lockstep_mock(vcan) == HilSettings("socketcan", "vcan0", True, True)
    real = HilSettings("socketcan", "can0")
    assert lockstep_mock(real) == real


def test_result_attributes_are_the_record_keys() -> None:
    record = {k: None for k in RESULT_KEYS} | {"completed": True, "peak_yaw_rad": 2.5e-6}
    result = HilResult(record, RunRecord(1))
    assert result.peak_yaw_rad == 2.5e-6 and result.completed is True
    assert set(RESULT_KEYS) <= set(dir(result))
    with pytest.raises(AttributeError, match="no field 'peak_yaw'"):
        _ = result.peak_yaw
    copy = result.as_dict()
    copy["completed"] = False
    assert result.completed is True


def test_moves_by_name_or_path(tmp_path: Path) -> None:
    assert resolve_move("y_x90").name == "y_x90.toml"
    own = tmp_path / "mine.toml"
    own.write_text("")
    assert resolve_move(own) == own
    with pytest.raises(HdriveError, match="standard: diagonal"):
        resolve_move("nonesuch")
