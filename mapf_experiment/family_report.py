"""The cross-family results of a budget with scenario families: where global context helps.

Each family of such a budget has its own results folder (``out/<family>/results.md``, written
by `mapf_experiment.results.write_results`). This module writes the summary above them,
``out/results.md`` with ``out/results/``:

- per family, the collision-free agent success and the collision rate of every controller
  at every N (mean [95% interval]: across training seeds for trained controllers);
- the **effect of global context**: for each comparison (`comparisons`: a world-model
  variant minus the variant it extends, or minus itself with its context ablated), family
  and N, the difference of the seeds' means
  with Welch's 95% interval (`mapf_experiment.intervals.difference_interval`), in a table and one
  figure per family (``results/context_<family>.png``); an interval that excludes 0 is the
  only thing this file calls an effect.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mapf_experiment.budgets import Budget, family_budget
from mapf_experiment.figures import plot_vs_agents
from mapf_experiment.intervals import clip_interval, difference_interval
from mapf_experiment.report import format_interval, pivot_table, write_csv, write_json, write_text

EFFECT_METRICS = ("agent_success_collision_free", "agent_success", "collision_rate")
"""The metrics whose context effect is reported, the first one in the figures."""

VARIANT_COMPARISONS = (("wm-mappo", "ippo"), ("wm-local", "ippo"), ("wm-local", "wm-mappo"),
                       ("wm-mappo", "mappo"))
"""(with context, without) between trained variants: WM-MAPPO's scene vector h over IPPO's
local view; wm-local's own context over IPPO and over WM-MAPPO's scene vector; h over
MAPPO's all-agents critic. Made for the N = train_agents policies and for each mixed crowd
whose policies the rows hold ("wm-local (mixed 10/20/40)" − "ippo (mixed 10/20/40)")."""

ABLATION_COMPARISONS = (("wm-local", "wm-local (context = 0)"),
                        ("wm-local", "wm-local (shuffled context)"),
                        ("wm-mappo", "wm-mappo (h = 0)"), ("wm-mappo", "wm-mappo (shuffled h)"))
"""The same policies with their context zeroed or taken from another scene: what the context
adds to a policy that was trained with it (for wm-local this also separates the map's
context from the robot's own position, which wm-local observes and IPPO does not)."""

EFFECTS_FILE = "context_effects.json"


def seed_means(rows: Sequence[Mapping[str, Any]], metric: str
               ) -> dict[tuple[str, int], list[float]]:
    """The mean of `metric` per training seed, by (controller, N); controllers with seeds only."""
    sums: dict[tuple[str, int], dict[Any, list[float]]] = {}
    for row in rows:
        seed = row.get("train_seed")
        if seed is None or row.get(metric) is None:
            continue
        sums.setdefault((row["controller"], row["n_agents"]), {}).setdefault(
            seed, []).append(float(row[metric]))
    return {key: [sum(v) / len(v) for _, v in sorted(by_seed.items())]
            for key, by_seed in sums.items()}


def comparisons(controllers: set[str]) -> list[tuple[str, str]]:
    """The (with context, without) pairs whose both controllers are in `controllers`.

    `VARIANT_COMPARISONS` (also per mixed crowd in `controllers`), then
    `ABLATION_COMPARISONS`.
    """
    crowds = sorted({label.split(" (mixed ", 1)[1].removesuffix(")") for label in controllers
                     if " (mixed " in label})
    pairs = [*VARIANT_COMPARISONS,
             *((f"{a} (mixed {crowd})", f"{b} (mixed {crowd})") for crowd in crowds
               for a, b in VARIANT_COMPARISONS),
             *ABLATION_COMPARISONS]
    return [(a, b) for a, b in pairs if a in controllers and b in controllers]


def context_effects(rows: Sequence[Mapping[str, Any]], family: str,
                    metrics: Sequence[str] = EFFECT_METRICS) -> list[dict[str, Any]]:
    """One summary per (comparison, N) present in `rows`: each metric's difference and interval.

    Summaries have the keys of `mapf_experiment.stats.summarize` (``controller`` holds the
    comparison, "wm-local − ippo"), so the tables and figures take them as they are. A bounded
    metric's interval is clipped to the range a difference can have ([-1, 1] for a rate).
    """
    means = {metric: seed_means(rows, metric) for metric in metrics}
    agents = sorted({n for (_, n) in means[metrics[0]]})
    effects = []
    for treated, baseline in comparisons({label for label, _ in means[metrics[0]]}):
        for n in agents:
            if (treated, n) not in means[metrics[0]] or (baseline, n) not in means[metrics[0]]:
                continue
            summary: dict[str, Any] = {"family": family, "controller": f"{treated} − {baseline}",
                                       "n_agents": n}
            for metric in metrics:
                interval = difference_interval(means[metric][treated, n],
                                               means[metric][baseline, n])
                low, high = clip_interval(interval.low, interval.high, (-1.0, 1.0))
                summary.update({metric: interval.mean, f"{metric}_low": low,
                                f"{metric}_high": high, f"{metric}_method": interval.method,
                                "n_seeds": interval.n})
            effects.append(summary)
    return effects


def verdict(effect: Mapping[str, Any], metric: str = EFFECT_METRICS[0]) -> str:
    """"better", "worse" or "no effect shown": whether the interval excludes 0, and its side."""
    low, high = effect.get(f"{metric}_low"), effect.get(f"{metric}_high")
    if low is None or high is None or low != low or high != high:
        return "no interval"
    if metric == "collision_rate":  # fewer collisions is better
        low, high = -high, -low
    if low > 0:
        return "better"
    if high < 0:
        return "worse"
    return "no effect shown"


def write_family_results(budget: Budget, out: Path,
                         rows_by_family: Mapping[str, Sequence[Mapping[str, Any]]]) -> Path:
    """out/results.md and out/results/ (effects JSON/CSV, figures) of a budget with families.

    `rows_by_family` holds each family's sweep rows; each family's own summaries are read from
    its results folder, which `write_results` wrote first.
    """
    results = out / "results"
    effects: list[dict[str, Any]] = []
    lines = [f"# Experiment results: budget `{budget.name}`, {len(budget.families)} scenario "
             "families", "",
             f"Produced by `mapf-experiment --budget {budget.name} --out {out}`. One world "
             "model (trained on the maps of every family: "
             f"{', '.join(budget.collect.scenarios) or 'open'}) serves every family; each "
             f"family's policies are trained on N={budget.train_agents}"
             + (f" (and {'/'.join(budget.trained_mixed)} on mixed crowds of "
                f"{'/'.join(map(str, budget.mixed_agents))})" if budget.trained_mixed else "")
             + f", {budget.ppo_steps:,} agent-steps, seeds {list(budget.seeds)}, and swept "
             f"over {budget.eval_episodes} held-out episodes per N. Each family's full "
             "tables and figures are in its own results.md.", ""]
    for family in budget.families:
        rows = rows_by_family.get(family, [])
        family_effects = context_effects(rows, family)
        effects += family_effects
        summary = json.loads((out / family / "results" / "sweep_summary.json")
                             .read_text(encoding="utf-8"))
        sweep = ", ".join(map(str, family_budget(budget, family).eval_agents))
        lines += [f"## {family} (N = {sweep}; [details]({family}/results.md))", "",
                  "Collision-free agent success (reached the goal and never in contact):", "",
                  pivot_table(summary, "agent_success_collision_free"), "",
                  "Collision rate (fraction of robot-steps in contact):", "",
                  pivot_table(summary, "collision_rate"), ""]
        if family_effects:
            figure = results / f"context_{family}.png"
            plot_vs_agents(family_effects, EFFECT_METRICS[0], figure,
                           title=f"{family}: effect of context on collision-free agent success",
                           ylabel="difference of means (95% Welch interval)",
                           series_key="controller")
            lines += ["Effect of context (difference of the seeds' means, Welch 95% "
                      "interval; verdict on collision-free agent success):", "",
                      effect_table(family_effects), "",
                      f"![context_{family}.png](results/{figure.name})", ""]
    write_json(results / EFFECTS_FILE, effects)
    write_csv(results / "context_effects.csv", effects)
    lines += ["## Budget", "", "```json", json.dumps(budget.to_dict(), indent=2), "```", ""]
    return write_text(out / "results.md", "\n".join(lines))


def effect_table(effects: Sequence[Mapping[str, Any]]) -> str:
    """One row per (comparison, N): each effect metric's difference [interval] and a verdict."""
    lines = ["| comparison | N | " + " | ".join(EFFECT_METRICS) + " | verdict |",
             "|" + "---|" * (len(EFFECT_METRICS) + 3)]
    for effect in effects:
        cells = [format_interval(effect[m], effect[f"{m}_low"], effect[f"{m}_high"],
                                 3 if m == "collision_rate" else 2) for m in EFFECT_METRICS]
        lines.append(f"| {effect['controller']} | {effect['n_agents']} | "
                     + " | ".join(cells) + f" | {verdict(effect)} |")
    return "\n".join(lines)
