"""Tests of mapf_experiment.report: interval formatting, markdown tables and atomic writers."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from mapf_experiment.intervals import Interval
from mapf_experiment.report import (
    format_interval,
    markdown_table,
    write_csv,
    write_json,
    write_text,
)


def test_format_interval_with_and_without_bounds():
    assert format_interval(0.8512, 0.7876, 0.9149) == "0.85 [0.79, 0.91]"
    assert format_interval(77.04, 70.0, 84.25, digits=1) == "77.0 [70.0, 84.2]"
    assert format_interval(0.85, math.nan, math.nan) == "0.85"
    assert format_interval(3.0, 1.0, 5.0, digits=0) == "3 [1, 5]"


@pytest.mark.parametrize("digits", [-1, 1.5, True])
def test_format_interval_rejects_bad_digits(digits):
    with pytest.raises(ValueError, match="digits must be an integer >= 0"):
        format_interval(1.0, 0.0, 2.0, digits=digits)


SUMMARIES = [
    {"controller": "heuristic", "n_agents": 8, "n_episodes": 10,
     "episode_success": 0.8, "episode_success_low": 0.4902, "episode_success_high": 0.9433,
     "makespan": 77.04, "makespan_low": math.nan, "makespan_high": math.nan},
    {"controller": "wm-mappo", "n_agents": 16, "n_episodes": 10,
     "episode_success": 0.5, "episode_success_low": 0.2366, "episode_success_high": 0.7634,
     "makespan": 101.26, "makespan_low": 90.5, "makespan_high": 112.0},
]


def test_markdown_table_has_a_header_an_alignment_row_and_one_row_per_summary():
    table = markdown_table(SUMMARIES, metrics=("episode_success", "makespan"))
    assert table.endswith("\n")
    lines = table.splitlines()
    assert lines == [
        "| controller | agents | episode success | makespan |",
        "|:---|:---|---:|---:|",
        "| heuristic | 8 | 0.80 [0.49, 0.94] | 77.0 |",
        "| wm-mappo | 16 | 0.50 [0.24, 0.76] | 101.3 [90.5, 112.0] |",
    ]


def test_markdown_table_default_metrics_have_readable_headers():
    full = {"controller": "random", "n_agents": 4}
    for metric in ("episode_success", "agent_success", "collisions_per_agent", "makespan",
                   "sum_of_costs", "return_per_agent"):
        full |= {metric: 1.0, f"{metric}_low": 0.5, f"{metric}_high": 1.5}
    header, _, row = markdown_table([full]).splitlines()
    assert header == ("| controller | agents | episode success | agent success | "
                      "collisions/agent | makespan | sum of costs | return/agent |")
    assert row == ("| random | 4 | 1.00 [0.50, 1.50] | 1.00 [0.50, 1.50] | 1.00 [0.50, 1.50] | "
                   "1.0 [0.5, 1.5] | 1.0 [0.5, 1.5] | 1.0 [0.5, 1.5] |")


def test_markdown_table_digits_override_and_extra_columns():
    table = markdown_table(SUMMARIES[:1], metrics=("makespan",),
                           columns=("controller", "n_episodes"), digits={"makespan": 3})
    assert table.splitlines()[0] == "| controller | episodes | makespan |"
    assert table.splitlines()[2] == "| heuristic | 10 | 77.040 |"
    assert markdown_table(SUMMARIES[:1], metrics=("episode_success",), digits=0
                          ).splitlines()[2] == "| heuristic | 8 | 1 [0, 1] |"


def test_markdown_table_escapes_pipes_in_cells():
    summary = {"controller": "a|b", "n_agents": 2, "makespan": 1.0}
    assert markdown_table([summary], metrics=("makespan",)).splitlines()[2] == (
        "| a\\|b | 2 | 1.0 |")


def test_markdown_table_rejects_a_summary_missing_a_metric():
    with pytest.raises(ValueError, match="metric 'agent_success' is missing"):
        markdown_table(SUMMARIES, metrics=("episode_success", "agent_success"))


def test_write_csv_round_trips_rows_with_the_union_of_their_keys(tmp_path):
    rows = [{"controller": "ippo", "n_agents": 8, "makespan": 77.5},
            {"controller": "random", "n_agents": 16, "train_seed": None, "extra": "x"},
            {"makespan": np.float64(0.1), "n_agents": np.int64(4)}]
    path = write_csv(tmp_path / "sub" / "rows.csv", rows)
    assert path == tmp_path / "sub" / "rows.csv"
    text = path.read_text()
    assert text.splitlines()[0] == "controller,n_agents,makespan,train_seed,extra"
    assert "\r" not in text
    with open(path, newline="") as handle:
        read = list(csv.DictReader(handle))
    assert read == [
        {"controller": "ippo", "n_agents": "8", "makespan": "77.5", "train_seed": "",
         "extra": ""},
        {"controller": "random", "n_agents": "16", "makespan": "", "train_seed": "",
         "extra": "x"},
        {"controller": "", "n_agents": "4", "makespan": "0.1", "train_seed": "", "extra": ""},
    ]


def test_write_csv_of_no_rows_is_an_empty_file(tmp_path):
    assert write_csv(tmp_path / "empty.csv", []).read_bytes() == b""


def test_write_json_round_trips_and_converts_numpy_and_nan(tmp_path):
    obj = {"mean": np.float32(0.5), "n": np.int64(3), "values": np.array([1.0, np.nan]),
           "low": math.nan, "high": math.inf, "nested": [{"x": (1, 2)}], "ok": True,
           "interval": Interval(1.0, math.nan, math.nan, 1, 0.95, "none"),
           "path": Path("a/b.png"), np.int64(7): "numpy key"}
    path = write_json(tmp_path / "out.json", obj)
    text = path.read_text()
    assert text.endswith("}\n")
    assert "NaN" not in text and "Infinity" not in text
    assert text.startswith('{\n  "mean": 0.5,')  # indent 2
    assert json.loads(text) == {
        "mean": 0.5, "n": 3, "values": [1.0, None], "low": None, "high": None,
        "nested": [{"x": [1, 2]}], "ok": True,
        "interval": {"mean": 1.0, "low": None, "high": None, "n": 1, "confidence": 0.95,
                     "method": "none"},
        "path": "a/b.png", "7": "numpy key"}


def test_write_json_that_fails_leaves_the_previous_file_untouched(tmp_path):
    path = write_json(tmp_path / "out.json", {"version": 1})
    before = path.read_bytes()
    with pytest.raises(TypeError, match="obj holds a set"):
        write_json(path, {"version": 2, "bad": {1, 2}})
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]  # no temporary left


def test_write_csv_that_fails_leaves_the_previous_file_untouched(tmp_path):
    path = write_csv(tmp_path / "rows.csv", [{"a": 1}])
    before = path.read_bytes()
    with pytest.raises(ValueError, match="rows must be mappings, row 1 is a list"):
        write_csv(path, [{"a": 2}, [3]])
    assert path.read_bytes() == before


def test_write_text_writes_utf8_atomically(tmp_path):
    path = write_text(tmp_path / "table.md", "| θ | N |\n")
    assert path.read_text(encoding="utf-8") == "| θ | N |\n"
    with pytest.raises(ValueError, match="text must be a str"):
        write_text(path, b"bytes")
    assert path.read_text(encoding="utf-8") == "| θ | N |\n"


def test_default_table_shows_the_collision_metrics_where_the_summaries_have_them():
    from mapf_env.metrics import METRICS
    from mapf_experiment.stats import summarize

    rows = [{"controller": "heuristic", "n_agents": 20, **dict.fromkeys(METRICS, 0.0),
             "collision_rate": 0.0123} for _ in range(3)]
    header, _, row = markdown_table(summarize(rows)).splitlines()
    assert header.count("|") == len(METRICS) + 3  # controller, agents and every metric
    assert ("collision-free episode success | agent success | collision-free agent success"
            in header)
    assert "| 0.012 [0.012, 0.012] |" in row  # the collision rate to 3 decimals
    old = [{key: value for key, value in r.items() if "collision_" not in key} for r in rows]
    header = markdown_table(summarize(old)).splitlines()[0]
    assert "collision-free" not in header and "collision rate" not in header
    assert "collisions/agent" in header
