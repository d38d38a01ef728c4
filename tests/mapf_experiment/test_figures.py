"""Tests of mapf_experiment.figures: the metric-vs-agents PNG."""

from __future__ import annotations

import math

import pytest
from matplotlib import image

from mapf_experiment.figures import DPI, FIGSIZE, _finite_runs, plot_vs_agents

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _summary(controller, n_agents, mean, low, high):
    return {"controller": controller, "n_agents": n_agents, "episode_success": mean,
            "episode_success_low": low, "episode_success_high": high}


SUMMARIES = [
    _summary("heuristic", 4, 1.0, 0.8, 1.0),
    _summary("heuristic", 8, 0.9, 0.7, 1.0),
    _summary("heuristic", 16, 0.6, 0.4, 0.8),
    _summary("wm-mappo", 16, 0.7, math.nan, math.nan),  # out of x order on purpose
    _summary("wm-mappo", 4, 0.95, 0.85, 1.0),
    _summary("wm-mappo", 8, 0.85, math.nan, math.nan),
    _summary("random", 8, 0.1, 0.0, 0.3),  # one point only
]


def _check_png(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    pixels = image.imread(path)
    assert pixels.shape[:2] == (round(FIGSIZE[1] * DPI), round(FIGSIZE[0] * DPI))
    assert pixels.std() > 0  # something was drawn


def test_plot_vs_agents_writes_a_png_of_the_set_size(tmp_path):
    path = plot_vs_agents(SUMMARIES, "episode_success", tmp_path / "fig" / "success.png",
                          title="success vs N", ylabel="episode success", ylim=(0, 1.05))
    assert path == tmp_path / "fig" / "success.png"
    _check_png(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["success.png"]


def test_plot_vs_agents_handles_nan_and_missing_bounds(tmp_path):
    summaries = [{"controller": "ippo", "n_agents": n, "return_per_agent": r}
                 for n, r in ((2, 1.5), (4, 1.0))]  # no _low/_high at all
    summaries.append({"controller": "mappo", "n_agents": 2, "return_per_agent": 2.0,
                      "return_per_agent_low": None, "return_per_agent_high": None})
    _check_png(plot_vs_agents(summaries, "return_per_agent", tmp_path / "return.png",
                              title="return", ylabel="return/agent"))


def test_finite_runs_split_at_points_without_bounds():
    points = [(1, 1, 0, 2), (2, 1, 0, 2), (3, 1, math.nan, math.nan), (4, 1, 0, 2),
              (5, math.nan, 0, 2)]
    assert _finite_runs(points) == [[(1, 1, 0, 2), (2, 1, 0, 2)], [(4, 1, 0, 2)]]


def test_plot_vs_agents_rejects_a_missing_metric(tmp_path):
    with pytest.raises(ValueError, match="metric 'makespan' is missing"):
        plot_vs_agents(SUMMARIES, "makespan", tmp_path / "x.png", title="t", ylabel="y")
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize(("summaries", "message"), [
    ([], "summaries must hold at least one summary"),
    ([_summary("a", 4, 1.0, 0.5, 1.0), _summary("a", 4, 0.5, 0.2, 0.8)],
     "several rows for controller='a', n_agents=4"),
    ([_summary("a", "four", 1.0, 0.5, 1.0)], "x_key 'n_agents' must hold numbers"),
    ([{"n_agents": 4, "episode_success": 1.0}], "series_key 'controller' is missing"),
])
def test_plot_vs_agents_rejects_bad_summaries(tmp_path, summaries, message):
    with pytest.raises(ValueError, match=message):
        plot_vs_agents(summaries, "episode_success", tmp_path / "x.png", title="t",
                       ylabel="y")
