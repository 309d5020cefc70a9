"""A campaign's results: the run table, the summary per move and strategy, the JSON document.

Pure functions of the rows (no Dask, no files but in :func:`write_table`), so the same rows
give the same table and summary.  The ratios are to ``independent`` on the same seeds (the
seeds where both runs finished), "how many times lower" as in ``hdrive-hil compare``: higher
is better.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hdrive_hil.campaign.tasks import BASELINE

__all__ = ["METRICS", "STATS", "document", "flatten", "summarize", "write_table"]

#: The record fields summarised, with the statistics taken of each.
METRICS = ("peak_yaw_rad", "peak_skew_m")
STATS = ("median", "p95", "worst")


def flatten(row: dict[str, Any]) -> dict[str, Any]:
    """A row with nested record fields spread out (``lateness_us`` -> ``lateness_us_p50``,
    ...), the shape of a table's columns; everything else unchanged."""
    flat: dict[str, Any] = {}
    for key, value in row.items():
        if isinstance(value, dict):
            for sub, v in value.items():
                flat[f"{key}_{sub}"] = v
        elif isinstance(value, list):
            continue  # per-repetition lists do not fit a run table (sweeps run once)
        else:
            flat[key] = value
    return flat


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return dict.fromkeys(STATS)
    arr = np.asarray(values, dtype=float)
    return {
        "median": float(np.median(arr)),
        "p95": float(np.percentile(arr, 95)),
        "worst": float(np.max(arr)),
    }


def _values(rows: Sequence[dict[str, Any]], key: str, seeds: set[int]) -> list[float]:
    return [
        float(r[key])
        for r in rows
        if r["seed"] in seeds and r.get(key) is not None and math.isfinite(float(r[key]))
    ]


def _ratio(base: float | None, this: float | None) -> float | None:
    if base is None or this is None or this <= 0.0:
        return None
    return base / this


def summarize(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (move, strategy), in the order the rows first name them.

    Each entry: ``move``, ``strategy``, ``runs``, ``stopped`` (runs that ended in a safety
    stop), ``worst_seed`` (the seed of the worst peak yaw), and for each of
    :data:`METRICS` its median, p95 (linear interpolation) and worst (maximum) over the runs
    (``peak_yaw_rad_median`` ...), and the same statistic of ``independent`` over this
    entry's seeds divided by this one's (``peak_yaw_rad_median_ratio`` ...; None without the
    baseline).
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["move"], r["strategy"]), []).append(r)
    out = []
    for (move, strategy), group in groups.items():
        seeds = {r["seed"] for r in group}
        base_rows = groups.get((move, BASELINE), [])
        common = seeds & {r["seed"] for r in base_rows}
        entry: dict[str, Any] = {
            "move": move,
            "strategy": strategy,
            "runs": len(group),
            "stopped": sum(1 for r in group if not r.get("completed", False)),
        }
        yaws = [(r["peak_yaw_rad"], r["seed"]) for r in group if r.get("peak_yaw_rad") is not None]
        entry["worst_seed"] = max(yaws)[1] if yaws else None
        for key in METRICS:
            this = _stats(_values(group, key, seeds))
            this_common = _stats(_values(group, key, common))
            base = _stats(_values(base_rows, key, common))
            for stat in STATS:
                entry[f"{key}_{stat}"] = this[stat]
            for stat in STATS:
                entry[f"{key}_{stat}_ratio"] = _ratio(base[stat], this_common[stat])
        out.append(entry)
    return out


def document(
    rows: Sequence[dict[str, Any]],
    *,
    workers: int,
    scheduler: str,
    perturb: float,
    seeds: int,
    failures: Sequence[dict[str, Any]] = (),
    cancelled: int = 0,
    interrupted: bool = False,
    wall_s: float | None = None,
    perturb_friction_law: bool = False,
) -> dict[str, Any]:
    """The JSON document of a campaign: ``runs`` (every row, with ``move``, ``strategy``,
    ``seed``), ``summary``, ``workers``, ``scheduler`` (``"local"`` or the address), and
    ``perturb``, ``perturb_friction_law``, ``seeds``, ``failures``, ``cancelled``,
    ``interrupted``, ``wall_s`` (with ``perturb`` and the seeds, every plant can be rebuilt)."""
    return {
        "runs": list(rows),
        "summary": summarize(rows),
        "workers": workers,
        "scheduler": scheduler,
        "perturb": perturb,
        "perturb_friction_law": perturb_friction_law,
        "seeds": seeds,
        "failures": list(failures),
        "cancelled": cancelled,
        "interrupted": interrupted,
        "wall_s": wall_s,
    }


def _columns(flat: Sequence[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(k for r in flat for k in r))


def write_table(rows: Sequence[dict[str, Any]], out_dir: Path, *, fmt: str = "auto") -> Path:
    """Write one row per run to ``out_dir/runs.parquet`` (``fmt`` "auto" where pyarrow is
    installed, or "parquet") or ``out_dir/runs.csv`` ("csv", or "auto" without pyarrow).

    CSV cells are ``str`` (floats round-trip exactly, an absent value is empty), so the same
    rows give the same bytes.
    """
    flat = [flatten(r) for r in rows]
    columns = _columns(flat)
    out_dir.mkdir(parents=True, exist_ok=True)
    if fmt == "auto":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            fmt = "csv"
        else:
            fmt = "parquet"
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist([{c: r.get(c) for c in columns} for r in flat])
        path = out_dir / "runs.parquet"
        pq.write_table(table, path)
        return path
    path = out_dir / "runs.csv"
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in flat:
            w.writerow(["" if r.get(c) is None else str(r[c]) for c in columns])
    return path
