"""Tests of mapf_experiment.intervals and mapf_experiment.stats.

Quantiles, intervals and summaries against hand-computed values.
"""

from __future__ import annotations

import math

import pytest

from mapf_env.metrics import METRICS
from mapf_experiment import intervals, stats
from mapf_experiment.intervals import (
    Interval,
    mean_interval,
    normal_quantile,
    t_quantile,
    wilson_interval,
)
from mapf_experiment.stats import summarize

# --------------------------------------------------------------------------------------------
# quantiles


@pytest.mark.parametrize(("df", "expected"), [
    (1, 12.7062), (2, 4.3027), (3, 3.1824), (5, 2.5706), (10, 2.2281), (30, 2.0423),
])
def test_t_quantile_matches_table_values(df, expected):
    assert t_quantile(0.975, df) == pytest.approx(expected, abs=5e-5)


@pytest.mark.parametrize("p", [1e-12, 0.001, 0.025, 0.3, 0.6, 0.975, 1 - 1e-9])
def test_t_quantile_df1_and_df2_match_their_closed_forms(p):
    # Cauchy: P(T > t) = atan(1/t)/π; written with the smaller tail, as tan(π(p - ½)) loses
    # precision near p = 0 and 1
    tail = min(p, 1 - p)
    cauchy = math.copysign(1 / math.tan(math.pi * tail), p - 0.5)
    df2 = (2 * p - 1) / math.sqrt(2 * p * (1 - p))
    assert t_quantile(p, 1) == pytest.approx(cauchy, rel=1e-10)
    assert t_quantile(p, 2) == pytest.approx(df2, rel=1e-10)


@pytest.mark.parametrize("p", [1e-10, 0.01, 0.2, 0.5, 0.9, 0.999])
def test_t_quantile_df3_inverts_the_closed_form_cdf(p):
    t = t_quantile(p, 3)
    # the CDF of t with 3 degrees of freedom, written out independently of the module
    cdf = 0.5 + (t / (math.sqrt(3) * (1 + t * t / 3)) + math.atan(t / math.sqrt(3))) / math.pi
    assert cdf == pytest.approx(p, rel=1e-10, abs=1e-15)


def test_t_quantile_is_odd_about_one_half_and_falls_with_df():
    assert t_quantile(0.5, 7) == 0.0
    assert t_quantile(0.1, 7) == pytest.approx(-t_quantile(0.9, 7), rel=1e-14)
    values = [t_quantile(0.975, df) for df in (1, 2, 4, 8, 16, 100, 1000, 2000, 2001, 10**6)]
    assert values == sorted(values, reverse=True)


def test_t_quantile_approaches_the_normal_quantile_for_large_df():
    assert t_quantile(0.975, 10**7) == pytest.approx(1.959963985, abs=1e-6)
    assert t_quantile(0.975, 1000) == pytest.approx(1.962339081, abs=1e-9)


@pytest.mark.parametrize("p", [0.6, 0.975, 0.995, 1 - 1e-6])
def test_t_quantile_series_and_expansion_agree_where_they_meet(p):
    df = intervals._SERIES_MAX_DF
    series = intervals._t_quantile_series(1 - p, df)
    expansion = intervals._t_quantile_expansion(normal_quantile(p), df)
    assert series == pytest.approx(expansion, rel=1e-12)


@pytest.mark.parametrize("p", [0.0, 1.0, -0.5, 1.5, math.nan, True, "0.5"])
def test_t_quantile_rejects_p_outside_the_open_unit_interval(p):
    with pytest.raises(ValueError, match=r"p must be .*\(0, 1\)"):
        t_quantile(p, 3)


@pytest.mark.parametrize("df", [0, -1, 2.5, True, None])
def test_t_quantile_rejects_df_that_is_not_a_positive_integer(df):
    with pytest.raises(ValueError, match="df must be an integer >= 1"):
        t_quantile(0.975, df)


def test_normal_quantile_known_values():
    assert normal_quantile(0.5) == 0.0
    assert normal_quantile(0.975) == pytest.approx(1.959963984540054, rel=1e-14)
    assert normal_quantile(0.8413447460685429) == pytest.approx(1.0, rel=1e-13)
    assert normal_quantile(0.025) == pytest.approx(-1.959963984540054, rel=1e-14)
    assert normal_quantile(1e-300) == pytest.approx(-37.047096, rel=1e-7)


def test_normal_quantile_rejects_p_outside_the_open_unit_interval():
    with pytest.raises(ValueError, match=r"p must be in \(0, 1\)"):
        normal_quantile(1.0)


# --------------------------------------------------------------------------------------------
# intervals


def test_mean_interval_of_one_to_five():
    interval = mean_interval([1, 2, 3, 4, 5])
    assert interval.mean == 3.0
    # t_{0.975,4} = 2.7764, s = √2.5
    assert interval.half_width == pytest.approx(2.7764 * math.sqrt(2.5) / math.sqrt(5),
                                                abs=1e-4)
    assert interval.half_width == pytest.approx(1.9632, abs=1e-4)
    assert interval.low == pytest.approx(3 - interval.half_width, rel=1e-12)
    assert (interval.n, interval.confidence, interval.method) == (5, 0.95, "t")


def test_mean_interval_other_confidence_uses_its_quantile():
    interval = mean_interval([1, 2, 3, 4, 5], confidence=0.9)
    # t_{0.95,4} = 2.1318
    assert interval.half_width == pytest.approx(2.1318 * math.sqrt(0.5), abs=1e-4)


def test_mean_interval_of_one_value_has_no_interval():
    interval = mean_interval([4.5])
    assert interval.mean == 4.5
    assert math.isnan(interval.low) and math.isnan(interval.high)
    assert math.isnan(interval.half_width)
    assert (interval.n, interval.method) == (1, "none")


def test_mean_interval_of_constant_values_has_zero_width():
    interval = mean_interval([0.1, 0.1, 0.1])
    assert interval.mean == interval.low == interval.high == 0.1
    assert interval.half_width == 0.0


@pytest.mark.parametrize(("values", "message"), [
    ([], "non-empty"),
    ([1.0, math.nan], "finite"),
    ([1.0, math.inf], "finite"),
    ([[1.0, 2.0]], "non-empty sequence"),
])
def test_mean_interval_rejects_bad_values(values, message):
    with pytest.raises(ValueError, match=message):
        mean_interval(values)


@pytest.mark.parametrize("confidence", [0.0, 1.0, 95])
def test_mean_interval_rejects_confidence_outside_the_unit_interval(confidence):
    with pytest.raises(ValueError, match=r"confidence must be in \(0, 1\)"):
        mean_interval([1.0, 2.0], confidence)


def test_wilson_interval_of_8_out_of_10():
    interval = wilson_interval(8, 10)
    assert interval.mean == 0.8
    assert interval.low == pytest.approx(0.4902, abs=1e-4)
    assert interval.high == pytest.approx(0.9433, abs=1e-4)
    assert (interval.n, interval.method) == (10, "wilson")


def test_wilson_interval_stays_inside_zero_and_one_at_the_edges():
    none = wilson_interval(0, 10)
    assert none.low == 0.0 and none.high == pytest.approx(0.2775, abs=1e-4)
    every = wilson_interval(10, 10)
    assert every.high == 1.0 and every.low == pytest.approx(0.7225, abs=1e-4)


@pytest.mark.parametrize(("successes", "n", "message"), [
    (11, 10, r"successes must be in \[0, n=10\]"),
    (-1, 10, r"successes must be in \[0, n=10\]"),
    (math.nan, 10, r"successes must be in \[0, n=10\]"),
    (0, 0, "n must be an integer >= 1"),
    (1, 2.0, "n must be an integer >= 1"),
])
def test_wilson_interval_rejects_bad_counts(successes, n, message):
    with pytest.raises(ValueError, match=message):
        wilson_interval(successes, n)


def test_interval_as_dict_holds_every_field():
    interval = Interval(0.5, 0.25, 0.75, 4, 0.95, "t")
    assert interval.as_dict() == {"mean": 0.5, "low": 0.25, "high": 0.75, "n": 4,
                                  "confidence": 0.95, "method": "t"}
    assert interval.half_width == 0.25


# --------------------------------------------------------------------------------------------
# summaries


def _row(controller, n_agents, train_seed, episode_success, agent_success):
    row = {"controller": controller, "n_agents": n_agents, "episode_success": episode_success,
           "agent_success": agent_success}
    if train_seed is not None:
        row["train_seed"] = train_seed
    return row


# made-up evaluation, deliberately out of order: group (ppo, 2) has two training seeds with
# 2 and 3 episodes; (heuristic, 2) is untrained (no train_seed)
ROWS = [
    _row("ppo", 4, 0, 0.0, 0.5),
    _row("ppo", 4, 1, 1.0, 1.0),
    _row("heuristic", 2, None, 1.0, 1.0),
    _row("ppo", 2, 0, 1.0, 1.0),
    _row("ppo", 2, 0, 0.0, 0.5),
    _row("ppo", 2, 1, 1.0, 1.0),
    _row("heuristic", 2, None, 1.0, 1.0),
    _row("ppo", 2, 1, 1.0, 1.0),
    _row("ppo", 2, 1, 0.0, 0.75),
]
TWO = ("episode_success", "agent_success")


def test_summarize_sorts_groups_by_their_key_values():
    summaries = summarize(ROWS, metrics=TWO)
    assert [(s["controller"], s["n_agents"]) for s in summaries] == [
        ("heuristic", 2), ("ppo", 2), ("ppo", 4)]
    assert [s["n_episodes"] for s in summaries] == [2, 5, 2]


def test_summarize_with_episodes_as_samples():
    ppo2 = summarize(ROWS, metrics=TWO)[1]
    # episode success 3/5, Wilson: centre (0.6 + z²/10) / (1 + z²/5), z = 1.96
    assert ppo2["episode_success"] == pytest.approx(0.6)
    assert ppo2["episode_success_low"] == pytest.approx(0.2307, abs=1e-4)
    assert ppo2["episode_success_high"] == pytest.approx(0.8824, abs=1e-4)
    # agent success [1, .5, 1, 1, .75]: mean .85, s² = (.0225·3 + .1225 + .01) / 4 = .05
    half = 2.7764 * math.sqrt(0.05) / math.sqrt(5)
    assert ppo2["agent_success"] == pytest.approx(0.85)
    assert ppo2["agent_success_low"] == pytest.approx(0.85 - half, abs=1e-4)
    assert ppo2["agent_success_high"] == 1.0  # 0.85 + 0.278 = 1.128, clipped to the rate's range
    assert "n_units" not in ppo2 and "unit" not in ppo2
    assert set(ppo2) == {"controller", "n_agents", "n_episodes", *TWO,
                         *(f"{m}_low" for m in TWO), *(f"{m}_high" for m in TWO)}


def test_summarize_with_train_seed_units_averages_within_seeds_first():
    ppo2 = summarize(ROWS, metrics=TWO, unit="train_seed")[1]
    assert (ppo2["unit"], ppo2["n_units"], ppo2["n_episodes"]) == ("train_seed", 2, 5)
    # seed means of episode success: 1/2 and 2/3 (not the pooled 3/5: each seed weighs the
    # same); t interval over two values a, b: mean ± t_{0.975,1} · |a - b| / 2
    # (7/12 ± 1.0589 = [-0.48, 1.64]: rates are clipped to [0, 1])
    assert ppo2["episode_success"] == pytest.approx(7 / 12)
    assert (ppo2["episode_success_low"], ppo2["episode_success_high"]) == (0.0, 1.0)
    # seed means of agent success: .75 and 11/12: 0.833 ± 1.059, clipped to [0, 1] too
    assert ppo2["agent_success"] == pytest.approx((0.75 + 11 / 12) / 2)
    assert (ppo2["agent_success_low"], ppo2["agent_success_high"]) == (0.0, 1.0)
    unclipped = [{**row, "return_per_agent": 10 * row["agent_success"]} for row in ROWS]
    returns = summarize(unclipped, metrics=("return_per_agent",), unit="train_seed")[1]
    assert returns["return_per_agent_high"] == pytest.approx(  # not a rate: not clipped
        10 * (0.75 + 11 / 12) / 2 + 10 * 12.7062 * (11 / 12 - 0.75) / 2, abs=1e-3)


def test_summarize_untrained_controller_falls_back_to_episode_units():
    heuristic = summarize(ROWS, metrics=TWO, unit="train_seed")[0]
    assert (heuristic["unit"], heuristic["n_units"]) == ("episode", 2)
    # 2/2 successes, Wilson: [n / (n + z²), 1] = [2 / 5.8415, 1] = [0.3424, 1]
    assert heuristic["episode_success_low"] == pytest.approx(0.3424, abs=1e-4)
    assert heuristic["episode_success_high"] == 1.0
    assert heuristic["agent_success_low"] == heuristic["agent_success_high"] == 1.0


def test_summarize_with_one_seed_per_group_has_nan_bounds():
    rows = [_row("ppo", 2, 0, 1.0, 1.0), _row("ppo", 2, 0, 0.0, 0.5)]
    (summary,) = summarize(rows, metrics=TWO, unit="train_seed")
    assert summary["n_units"] == 1
    assert summary["agent_success"] == 0.75
    assert math.isnan(summary["agent_success_low"]) and math.isnan(summary["agent_success_high"])


def test_summarize_default_metrics_cover_every_metric():
    row = dict.fromkeys(METRICS, 1.0) | {"controller": "random", "n_agents": 8}
    (summary,) = summarize([row, dict(row)])
    for metric in METRICS:
        assert summary[metric] == 1.0
        assert f"{metric}_low" in summary and f"{metric}_high" in summary


def test_summarize_rejects_a_row_missing_a_metric():
    rows = [*ROWS, {"controller": "ppo", "n_agents": 2, "episode_success": 1.0}]
    with pytest.raises(ValueError, match="metric 'agent_success' is missing"):
        summarize(rows, metrics=TWO)


@pytest.mark.parametrize(("rows", "kwargs", "message"), [
    ([], {}, "rows must hold at least one row"),
    (ROWS, {"metrics": ()}, "metrics must name at least one metric"),
    (ROWS, {"metrics": TWO, "unit": "n_agents"}, "must not be one of group_by"),
    ([_row("ppo", 2, 0, 0.5, 1.0)], {"metrics": TWO}, "must be 0 or 1 per episode"),
    ([_row("ppo", 2, 0, math.nan, 1.0)], {"metrics": TWO}, "must be a finite number"),
    ([_row("ppo", 2, 0, 1.0, 1.0), _row("ppo", 2, None, 1.0, 1.0)],
     {"metrics": TWO, "unit": "train_seed"}, "missing or None in some rows"),
    (ROWS, {"metrics": TWO, "confidence": 1.0}, r"confidence must be in \(0, 1\)"),
])
def test_summarize_rejects_bad_input(rows, kwargs, message):
    with pytest.raises(ValueError, match=message):
        summarize(rows, **kwargs)


# --------------------------------------------------------------------------------------------
# declared ranges


def test_every_metric_has_a_declared_range():
    from mapf_experiment.sweep import METRIC_KEYS

    assert set(METRICS) | set(METRIC_KEYS) <= set(stats.METRIC_RANGES)
    assert {"episode_success", "agent_success", "safe_rate", "finish_rate",
            *stats.COLLISION_METRICS} == stats.RATE_METRICS
    assert stats.METRIC_RANGES["return_per_agent"] == (-math.inf, math.inf)
    for metric in ("collisions_per_agent", "makespan", "sum_of_costs"):
        assert stats.METRIC_RANGES[metric] == (0.0, math.inf)


def test_collisions_never_get_a_negative_bound():
    """The reproduction of a negative collision bound that mapf-eval reported.

    mapf-eval heuristic --agents 20 --episodes 4 gave these collisions per agent and reported
    0.42 [-0.40, 1.25].
    """
    values = [0.1, 0.2, 1.2, 0.2]
    t = mean_interval(values)
    assert t.low == pytest.approx(-0.40, abs=0.01) and t.high == pytest.approx(1.25, abs=0.01)
    rows = [{"controller": "heuristic", "n_agents": 20, "collisions_per_agent": value}
            for value in values]
    (summary,) = summarize(rows, metrics=("collisions_per_agent",))
    assert summary["collisions_per_agent"] == pytest.approx(0.425)
    assert summary["collisions_per_agent_low"] == 0.0  # clipped to the range [0, inf)
    assert summary["collisions_per_agent_high"] == t.high  # the side inside is unchanged


def test_mapf_eval_heuristic_reports_no_negative_interval(tmp_path):
    import json

    from mapf_experiment.cli import eval_main

    assert eval_main(["heuristic", "--agents", "20", "--episodes", "4",
                      "--out", str(tmp_path)]) == 0
    (summary,) = json.loads((tmp_path / "summary.json").read_text())
    for metric, (low, high) in stats.METRIC_RANGES.items():
        if metric in summary:
            assert (low <= summary[f"{metric}_low"] <= summary[metric]
                    <= summary[f"{metric}_high"] <= high), metric


@pytest.mark.parametrize("unit", [None, "train_seed"])
def test_intervals_never_leave_the_declared_ranges(unit):
    import random

    generator = random.Random(0)
    draws = {
        "episode_success": lambda: float(generator.random() < 0.2),
        "agent_success": lambda: min(1.0, generator.expovariate(1.0) / 8),
        "collisions_per_agent": lambda: generator.expovariate(1.0) ** 3,
        "makespan": lambda: generator.choice([3.0, 128.0]),
        "sum_of_costs": lambda: generator.expovariate(0.01),
        "return_per_agent": lambda: generator.gauss(0.0, 50.0),
    }
    for trial in range(40):
        rows = [{"controller": "c", "n_agents": 2, "train_seed": episode % (2 + trial % 3),
                 **{metric: draw() for metric, draw in draws.items()}}
                for episode in range(2 + trial % 5)]
        (summary,) = summarize(rows, unit=unit)
        for metric, (low, high) in stats.METRIC_RANGES.items():
            if metric not in summary:
                continue
            bounds = summary[f"{metric}_low"], summary[f"{metric}_high"]
            if math.isnan(bounds[0]):  # one unit: no interval
                continue
            assert low <= bounds[0] <= summary[metric] <= bounds[1] <= high, (trial, metric)


def test_ranges_can_be_given_and_must_be_declared():
    rows = [{"controller": "c", "n_agents": 2, "speed": value} for value in (0.1, 0.2, 1.5)]
    with pytest.raises(ValueError, match=r"metric 'speed' has no declared range.*METRIC_RANGES"):
        summarize(rows, metrics=("speed",))
    (summary,) = summarize(rows, metrics=("speed",), ranges={"speed": (0.0, 1.5)})
    assert summary["speed_low"] == 0.0 and summary["speed_high"] == 1.5
    with pytest.raises(ValueError, match=r"range of metric 'speed' must have low <= high"):
        summarize(rows, metrics=("speed",), ranges={"speed": (1.0, 0.0)})
    negative = [{"controller": "c", "n_agents": 2, "makespan": value} for value in (3.0, -1.0)]
    with pytest.raises(ValueError, match=r"'makespan' must lie in its declared range"):
        summarize(negative, metrics=("makespan",))


# --------------------------------------------------------------------------------------------
# collision-aware metrics and rows from older code

OLD = ("episode_success", "agent_success", "collisions_per_agent", "makespan", "sum_of_costs",
       "return_per_agent")
"""The metrics of rows written before the collision-aware ones existed."""


def _rows(metrics, n=4):
    return [{"controller": "heuristic", "n_agents": 20, "episode": i,
             **{m: float(i % 2) for m in metrics}} for i in range(n)]


def test_default_metrics_are_all_metrics_for_new_rows_and_the_old_ones_for_old_rows():
    assert stats.default_metrics(_rows(METRICS)) == METRICS
    assert stats.default_metrics(_rows(OLD)) == OLD
    # an experiment resumed over older evaluation files: only some rows hold them
    assert stats.default_metrics(_rows(METRICS) + _rows(OLD)) == OLD
    (summary,) = summarize(_rows(OLD))
    assert "collision_rate" not in summary and summary["agent_success"] == 0.5
    (summary,) = summarize(_rows(METRICS))
    assert summary["agent_success_collision_free"] == 0.5 and "collision_rate_low" in summary


def test_old_and_new_controllers_in_one_table_show_the_new_metrics_where_they_exist():
    """ORCA evaluated today beside a heuristic evaluated before the safety metrics."""
    from mapf_experiment.report import markdown_table

    before = _rows(METRICS)
    for row in before:
        for metric in stats.SAFETY_METRICS:
            del row[metric]
    after = [{**row, "controller": "orca (privileged)"} for row in _rows(METRICS)]
    old, new = summarize(before + after)  # sorted: "heuristic", then "orca (privileged)"
    assert "safe_rate" not in old and new["safe_rate"] == 0.5
    assert old["agent_success_collision_free"] == new["agent_success_collision_free"] == 0.5
    table = markdown_table([old, new]).splitlines()
    assert "safe rate" in table[0] and "extra time (s)" in table[0]
    cells = [line.split(" | ") for line in table[2:]]
    safe = table[0].split(" | ").index("safe rate")
    assert cells[0][safe] == "–" and cells[1][safe].startswith("0.50")


def test_old_rows_still_miss_a_collision_metric_asked_for_by_name():
    with pytest.raises(ValueError, match="'episode_success_collision_free' is missing"):
        summarize(_rows(OLD), metrics=METRICS)
    with pytest.raises(ValueError, match="'makespan' is missing"):  # the others stay required
        summarize(_rows(set(METRICS) - {"makespan"}))


def test_collision_free_episode_success_is_a_proportion_with_a_wilson_interval():
    (summary,) = summarize(_rows(METRICS), metrics=("episode_success_collision_free",))
    wilson = wilson_interval(2, 4)
    assert (summary["episode_success_collision_free_low"],
            summary["episode_success_collision_free_high"]) == (wilson.low, wilson.high)
    rows = _rows(METRICS)
    rows[0]["episode_success_collision_free"] = 0.5
    with pytest.raises(ValueError, match="must be 0 or 1 per episode"):
        summarize(rows, metrics=("episode_success_collision_free",))
    rows[0]["collision_rate"] = 1.5
    with pytest.raises(ValueError, match=r"'collision_rate' must lie in its declared range"):
        summarize(rows, metrics=("collision_rate",))


def test_difference_interval_is_welchs():
    # s1² = 0.01, s2² = 0.0025, n = 3: se² = 0.01/3 + 0.0025/3, Welch df = 2.94 → 2
    interval = intervals.difference_interval([0.5, 0.6, 0.7], [0.3, 0.35, 0.4])
    se = math.sqrt(0.01 / 3 + 0.0025 / 3)
    assert interval.mean == pytest.approx(0.25) and interval.method == "welch"
    assert interval.high - interval.mean == pytest.approx(intervals.t_quantile(0.975, 2) * se)
    assert interval.n == 3
    swapped = intervals.difference_interval([0.3, 0.35, 0.4], [0.5, 0.6, 0.7])
    assert (swapped.low, swapped.high) == pytest.approx((-interval.high, -interval.low))
    # equal variances and sizes: Welch df = 2(n - 1), the pooled t interval
    equal = intervals.difference_interval([1.0, 2.0, 3.0], [0.0, 1.0, 2.0])
    assert equal.high - equal.mean == pytest.approx(intervals.t_quantile(0.975, 4)
                                                    * math.sqrt(2 / 3))


def test_difference_interval_of_constant_or_single_samples():
    constant = intervals.difference_interval([0.5, 0.5], [0.25, 0.25])
    assert (constant.low, constant.mean, constant.high) == (0.25, 0.25, 0.25)
    single = intervals.difference_interval([0.5], [0.25, 0.5])
    assert single.method == "none" and math.isnan(single.low) and single.mean == 0.125
    with pytest.raises(ValueError, match="non-empty"):
        intervals.difference_interval([], [1.0])
