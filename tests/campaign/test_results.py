"""Campaign tasks and results without Dask: the task list, the row, the summary, the table."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from hdrive_hil.campaign.results import document, flatten, summarize, write_table
from hdrive_hil.campaign.tasks import RunTask, make_tasks, run_task
from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.errors import HdriveError
from hdrive_hil.loop.session import RunSpec, simulate

Y_X0 = STANDARD_MOVES_DIR / "y_x0.toml"
Y_X90 = STANDARD_MOVES_DIR / "y_x90.toml"


def test_run_task_is_simulates_record() -> None:
    task = RunTask(str(Y_X90), "decoupled", 4, 0.1)
    row = run_task(task)
    record = simulate(RunSpec(Y_X90, "decoupled"), perturb=0.1, seed=4).record
    assert list(row)[:3] == ["move", "strategy", "seed"]
    assert (row["move"], row["strategy"], row["seed"]) == ("y_x90", "decoupled", 4)
    digests = {k: row.pop(k) for k in ("params_digest", "plant_params_digest")}
    assert row == {"move": "y_x90", "seed": 4, **record}
    assert row["peak_yaw_rad"] > 0
    assert digests["params_digest"] == digests["plant_params_digest"]  # one file for both
    assert digests["params_digest"].startswith("sha256:")


def test_make_tasks_every_combination_baseline_first() -> None:
    tasks = make_tasks([Y_X0, Y_X90], ["observer", "decoupled"], perturb=0.1, seeds=3)
    assert len(tasks) == 2 * 3 * 3  # independent added for the ratios
    assert [t.strategy for t in tasks[:9:3]] == ["independent", "observer", "decoupled"]
    assert [t.seed for t in tasks[:3]] == [0, 1, 2]
    assert {t.move_name for t in tasks} == {"y_x0", "y_x90"}
    assert all(Path(t.move).is_absolute() and t.perturb == 0.1 for t in tasks)


@pytest.mark.parametrize(
    ("moves", "strategies", "seeds", "message"),
    [
        ([Y_X0], ["nope"], 2, "unknown strategy 'nope'"),
        ([Path("no/such/move.toml")], ["observer"], 2, "move.toml"),
        ([Y_X0, Y_X0.parent / "." / "y_x0.toml"], ["observer"], 2, None),  # same file twice: ok
        ([Y_X0], ["observer"], 0, "--seeds 0"),
        ([], ["observer"], 2, "at least one --move"),
    ],
)
def test_make_tasks_checks_inputs(
    moves: list[Path], strategies: list[str], seeds: int, message: str | None
) -> None:
    if message is None:
        assert len(make_tasks(moves, strategies, perturb=0.0, seeds=seeds)) == 2 * seeds
        return
    with pytest.raises(HdriveError, match=message.replace(".", r"\.")):
        make_tasks(moves, strategies, perturb=0.0, seeds=seeds)


def test_make_tasks_refuses_two_moves_of_one_name(tmp_path: Path) -> None:
    other = tmp_path / "y_x0.toml"
    other.write_text(Y_X0.read_text())
    with pytest.raises(HdriveError, match="share a name"):
        make_tasks([Y_X0, other], ["observer"], perturb=0.0, seeds=1)


def _row(strategy: str, seed: int, yaw: float, skew: float, completed: bool = True) -> dict:
    return {"move": "m", "strategy": strategy, "seed": seed, "completed": completed,
            "peak_yaw_rad": yaw, "peak_skew_m": skew, "lateness_us": {"p50": None}}  # fmt: skip


def test_summary_statistics_and_ratios_on_common_seeds() -> None:
    base = [
        _row("independent", s, y, 10e-6 * (s + 1))
        for s, y in enumerate([1e-5, 2e-5, 3e-5, 4e-5, 1e-4])
    ]
    # the other strategy lacks seed 4 (say it failed): its ratio uses seeds 0-3 of both
    other = [_row("observer", s, y, 1e-6, s != 2) for s, y in enumerate([1e-6, 2e-6, 5e-6, 1e-6])]
    summary = {s["strategy"]: s for s in summarize(base + other)}
    ind, obs = summary["independent"], summary["observer"]
    assert (ind["runs"], ind["stopped"], obs["runs"], obs["stopped"]) == (5, 0, 4, 1)
    assert ind["peak_yaw_rad_median"] == pytest.approx(3e-5)
    assert ind["peak_yaw_rad_p95"] == pytest.approx(4e-5 + 0.8 * 6e-5)  # linear interpolation
    assert ind["peak_yaw_rad_worst"] == pytest.approx(1e-4) and ind["worst_seed"] == 4
    assert ind["peak_yaw_rad_median_ratio"] == pytest.approx(1.0)
    assert obs["peak_yaw_rad_median"] == pytest.approx(1.5e-6) and obs["worst_seed"] == 2
    # independent on seeds 0-3: median 2.5e-5, worst 4e-5 (not its seed-4 1e-4)
    assert obs["peak_yaw_rad_median_ratio"] == pytest.approx(2.5e-5 / 1.5e-6)
    assert obs["peak_yaw_rad_worst_ratio"] == pytest.approx(4e-5 / 5e-6)
    assert obs["peak_skew_m_worst_ratio"] == pytest.approx(40e-6 / 1e-6)


def test_summary_without_baseline_has_no_ratio() -> None:
    (entry,) = summarize([_row("observer", 0, 1e-6, 1e-6)])
    assert entry["peak_yaw_rad_median"] == 1e-6
    assert entry["peak_yaw_rad_median_ratio"] is None


def test_document_keys() -> None:
    doc = document([_row("independent", 0, 1e-5, 1e-5)], workers=2, scheduler="local",
                   perturb=0.1, seeds=1)  # fmt: skip
    assert {"runs", "summary", "workers", "scheduler"} <= set(doc)
    assert doc["workers"] == 2 and doc["scheduler"] == "local" and len(doc["runs"]) == 1


def test_csv_table_round_trips_and_is_byte_stable(tmp_path: Path) -> None:
    rows = [_row("independent", 0, 1.234567890123e-5, 3e-6), _row("observer", 1, 2e-7, 1e-6)]
    a = write_table(rows, tmp_path / "a", fmt="csv")
    b = write_table(rows, tmp_path / "b", fmt="csv")
    assert a.name == "runs.csv" and a.read_bytes() == b.read_bytes()
    with a.open(newline="") as f:
        back = list(csv.DictReader(f))
    assert list(back[0]) == list(flatten(rows[0]))  # lateness_us -> lateness_us_p50
    assert float(back[0]["peak_yaw_rad"]) == 1.234567890123e-5  # exact
    assert back[1]["strategy"] == "observer" and back[1]["lateness_us_p50"] == ""


def test_parquet_table(tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    rows = [_row("independent", 0, 1.5e-5, 3e-6), _row("observer", 1, 2e-7, 1e-6)]
    path = write_table(rows, tmp_path, fmt="parquet")
    back = pq.read_table(path).to_pylist()
    assert back == [flatten(r) for r in rows]
