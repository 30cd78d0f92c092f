"""The sweep's table and report, from rows (no Ray needed)."""

from __future__ import annotations

import csv
from pathlib import Path

from tagvio.sweep.report import means_table, write_sweep_report
from tagvio.sweep.results import COLUMNS, read_results, write_results

ROWS = [
    {"recording": "a", "seed": 0, "overrides": "k=1", "status": "ok", "ate_rmse_m": 0.1, "rpe_rmse_m": 0.2,
     "report": "cells/a/set0/run/report.html", "reused": False},
    {"recording": "a", "seed": 1, "overrides": "k=1", "status": "ok", "ate_rmse_m": 0.3, "rpe_rmse_m": 0.2},
    {"recording": "a", "seed": 0, "overrides": "k=2", "status": "ok", "ate_rmse_m": 0.15, "rpe_rmse_m": 0.1},
    {"recording": "a", "seed": 1, "overrides": "k=2", "status": "failed", "error": "boom",
     "ate_rmse_m": None},
    {"recording": "b", "seed": None, "overrides": "k=1", "status": "ok", "ate_rmse_m": 1 / 3},
    {"recording": "b", "seed": None, "overrides": "k=2", "status": "ok", "ate_rmse_m": 0.5},
]


def test_results_round_trip_every_digit(tmp_path: Path) -> None:
    write_results(tmp_path, ROWS)
    with open(tmp_path / "results.csv") as f:
        table = list(csv.DictReader(f))
    assert tuple(table[0]) == COLUMNS
    assert float(table[4]["ate_rmse_m"]) == 1 / 3
    assert table[3]["status"] == "failed" and table[3]["error"] == "boom" and table[3]["ate_rmse_m"] == ""
    assert table[4]["seed"] == "" and table[0]["reused"] == "false"
    assert [r["ate_rmse_m"] for r in read_results(tmp_path)] == [r["ate_rmse_m"] for r in ROWS]


def test_means_over_ok_cells_and_the_best_per_recording() -> None:
    settings, recordings, cells, best = means_table(ROWS, "ate_rmse_m")
    assert settings == ["k=1", "k=2"] and recordings == ["a", "b"]
    assert cells[("k=1", "a")][:2] == (0.2, 2) and cells[("k=2", "a")] == (0.15, 1, 2)
    assert best == {"a": "k=2", "b": "k=1"}


def test_report_has_box_plots_marks_and_links(tmp_path: Path) -> None:
    rows = [{**ROWS[0], "report": str(tmp_path / ROWS[0]["report"])}, *ROWS[1:]]
    text = write_sweep_report(tmp_path, rows).read_text()
    assert text.count("<img") == 2  # ATE and RPE
    assert text.count("&#9733;</td>") == 2 + 1  # ATE: a and b; RPE: only a has values
    assert '<a href="cells/a/set0/run/report.html">' in text
    assert "(1 of 2 failed)" in text and "boom" in text
