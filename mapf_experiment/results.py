"""The results of one experiment part: rows, summaries, figures and results.md.

`write_results` writes, into ``out/results/``, the sweep and Fig 5.3 rows (CSV), their
summaries (CSV/JSON: `mapf_experiment.stats.summarize`, one sample per training seed for a
trained controller), the provenance record (`mapf_experiment.results_provenance`) and the
figures, and ``out/results.md`` with the tables, the figures, the configuration, the seeds and
the source revisions. Everything is rewritten from the rows on every call (cheap).

**Figures.** ``success_vs_agents.png`` (episode success, Fig 5.4 analogue),
``agent_success_vs_agents.png``, their collision-free counterparts
``collision_free_success_vs_agents.png`` and ``collision_free_agent_success_vs_agents.png``
and ``collision_rate_vs_agents.png``, ``safe_rate_vs_agents.png`` (of the controllers whose
rows hold it) (`mapf_env.metrics`; left out when the sweep rows come from code older than
those metrics), ``return_vs_agents.png`` (mean episode return per agent of policies trained
and evaluated at each N: Fig 5.3 analogue), and per variant the learning curves and the
thesis-preset diagnosis (`learning_figures`).
"""

from __future__ import annotations

import json
import platform
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from mapf_experiment.budgets import Budget
from mapf_experiment.figures import plot_vs_agents
from mapf_experiment.labels import ControllerId, slug
from mapf_experiment.report import markdown_table, write_csv, write_json, write_text
from mapf_experiment.results_provenance import (
    PROVENANCE_FILE,
    experiment_provenance,
    source_lines,
)
from mapf_experiment.stats import summarize
from mapf_experiment.sweep import EVAL_SEED, SEED_STRIDE
from mapf_experiment.training_curves import Curve, plot_training_curves
from sb3_ext.diagnostics_file import DIAGNOSTICS_FILE


def write_results(budget: Budget, out: Path, sweep_rows: list[dict[str, Any]],
                  return_rows: list[dict[str, Any]], runs: Iterable[Path] = (),
                  curves: dict[tuple[ControllerId, int, int], Path] | None = None) -> Path:
    """Rows, summaries, figures, provenance.json and results.md (always rewritten: cheap).

    `runs` are the trained run folders, whose provenance is gathered; `curves` the Fig 5.3
    runs by (controller, N, seed), whose diagnostics give the learning-curve figures
    (`learning_figures`).
    """
    results = out / "results"
    source = experiment_provenance(out, runs)
    write_json(results / PROVENANCE_FILE, source)
    sweep = summarize(sweep_rows, unit="train_seed")
    write_csv(results / "sweep_rows.csv", sweep_rows)
    write_csv(results / "sweep_summary.csv", sweep)
    write_json(results / "sweep_summary.json", sweep)
    figures = {
        "success_vs_agents.png": plot_vs_agents(
            sweep, "episode_success", results / "success_vs_agents.png",
            title=f"Episode success vs N (trained on N={budget.train_agents})",
            ylabel="episode success (all robots on goal)", ylim=(-0.02, 1.02)),
        "agent_success_vs_agents.png": plot_vs_agents(
            sweep, "agent_success", results / "agent_success_vs_agents.png",
            title=f"Agent success vs N (trained on N={budget.train_agents})",
            ylabel="agent success (fraction of robots)", ylim=(-0.02, 1.02)),
    }
    figures.update(_collision_figures(budget, results, sweep))
    returns: list[dict[str, Any]] = []
    if return_rows:
        returns = summarize(return_rows, unit="train_seed")
        write_csv(results / "return_rows.csv", return_rows)
        write_csv(results / "return_summary.csv", returns)
        write_json(results / "return_summary.json", returns)
        figures["return_vs_agents.png"] = plot_vs_agents(
            returns, "return_per_agent", results / "return_vs_agents.png",
            title="Mean episode return per agent, trained and evaluated at N",
            ylabel="return per agent")
    figures.update(learning_figures(budget, results, curves or {}))
    text = results_markdown(budget, out, sweep, returns, figures, source)
    return write_text(out / "results.md", text)


def _collision_figures(budget: Budget, results: Path, sweep: list[dict[str, Any]]
                       ) -> dict[str, Path]:
    """The figures of the collision-aware metrics that the sweep summaries hold."""
    trained = f"trained on N={budget.train_agents}"
    plots = {
        "collision_free_success_vs_agents.png": (
            "episode_success_collision_free", f"Collision-free episode success vs N ({trained})",
            "episode success, no robot ever in collision", (-0.02, 1.02)),
        "collision_free_agent_success_vs_agents.png": (
            "agent_success_collision_free", f"Collision-free agent success vs N ({trained})",
            "fraction of robots on goal, never in collision before", (-0.02, 1.02)),
        "collision_rate_vs_agents.png": (
            "collision_rate", f"Collision rate vs N ({trained})",
            "fraction of robot-steps in collision", None),
    }
    figures = {name: plot_vs_agents(sweep, metric, results / name, title=title,
                                    ylabel=ylabel, ylim=ylim)
               for name, (metric, title, ylabel, ylim) in plots.items()
               if all(metric in summary for summary in sweep)}
    safe = [summary for summary in sweep if "safe_rate" in summary]  # newer rows only
    if safe:
        figures["safe_rate_vs_agents.png"] = plot_vs_agents(
            safe, "safe_rate", results / "safe_rate_vs_agents.png",
            title=f"Safe rate vs N ({trained})",
            ylabel="fraction of robots never in collision", ylim=(-0.02, 1.02))
    return figures


LEARNING_METRICS = ("mapf/agent_success", "mapf/return_per_agent")
DIAGNOSIS_METRICS = ("mapf/agent_success", "mapf/return_collision", "mapf/return_progress",
                     "mapf/collisions_per_agent", "diag/action_norm", "diag/log_std",
                     "diag/advantage_std", "train/explained_variance")


def learning_figures(budget: Budget, results: Path,
                     curves: dict[tuple[ControllerId, int, int], Path]) -> dict[str, Path]:
    """Per variant: learning curves at every N, and a diagnosis figure of the thesis preset.

    ``learning_<algo>.png``: agent success and return per agent of the training episodes vs
    agent-steps, one line per N (first training seed; the thesis-preset runs dashed).
    ``diagnosis_<algo>.png`` (when the budget has thesis-preset runs): the reward terms,
    contacts, mean force, log-std, advantage scale and explained variance of the thesis
    preset's runs next to the budget preset's at the same N. Runs without a diagnostics.csv
    (trained before it existed) are left out.
    """
    seed = budget.return_seeds[0] if budget.return_seeds else None
    figures: dict[str, Path] = {}
    for algo in budget.algos:
        runs = {(controller, n): run / DIAGNOSTICS_FILE
                for (controller, n, s), run in curves.items()
                if s == seed and (run / DIAGNOSTICS_FILE).exists()}
        mine = {n: runs[c, n] for c, n in sorted(runs, key=lambda key: key[1])
                if c == ControllerId(algo)}
        theirs = {n: runs[c, n] for c, n in sorted(runs, key=lambda key: key[1])
                  if c == ControllerId(algo, preset="thesis")}  # none if the budget's is thesis
        if not mine:
            continue
        name = f"learning_{slug(algo)}.png"
        figures[name] = plot_training_curves(
            [_curve(n, path, False) for n, path in mine.items()]
            + [_curve(n, path, True) for n, path in theirs.items()],
            LEARNING_METRICS, results / name,
            title=f"{algo}: training episodes while training at N ({budget.preset} preset)")
        compared = [n for n in theirs if n in mine]
        if compared:
            name = f"diagnosis_{slug(algo)}.png"
            figures[name] = plot_training_curves(
                [curve for n in compared
                 for curve in (_curve(n, theirs[n], True), _curve(n, mine[n], False))],
                DIAGNOSIS_METRICS, results / name, columns=4,
                title=f"{algo}: what training does, thesis preset (dashed) vs "
                      f"{budget.preset}")
    return figures


def _curve(n_agents: int, path: Path, thesis: bool) -> Curve:
    """One line of a learning figure: "N=40", dashed and marked for a thesis-preset run."""
    return Curve(f"N={n_agents}" + (" (thesis preset)" if thesis else ""), path, dashed=thesis)


def results_markdown(budget: Budget, out: Path, sweep: list[dict[str, Any]],
                     returns: list[dict[str, Any]], figures: dict[str, Path],
                     source: dict[str, Any] | None = None) -> str:
    """The text of results.md: what was run, the tables and the figures.

    What was run is the budget, seeds, source revisions and versions. `source` is
    `experiment_provenance`'s record.
    """
    from sb3_ext.runs import versions  # its module loads SB3 and torch

    top, _, family = budget.name.partition("/")  # a family's budget: "<budget>/<family>"
    command = f"`mapf-experiment --budget {top} --out {out.parent if family else out}`" + (
        f" (scenario family `{family}`, in {family}/)" if family else "")
    lines = [
        f"# Experiment results: budget `{budget.name}`", "",
        f"Produced by {command} on {platform.platform()} "
        f"({platform.processor() or 'cpu'}).", "",
        "## Generalization sweep (Fig 5.4 analogue)", "",
        f"Policies trained on N={budget.train_agents} for {budget.ppo_steps:,} agent-steps, "
        f"seeds {list(budget.seeds)}, preset `{budget.preset}`"
        + (f" (and on mixed crowds of {'/'.join(map(str, budget.mixed_agents))} robots, "
           "one scene of each count in turn, in one batch)" if budget.mixed_agents else "")
        + f"; evaluated on N={list(budget.eval_agents)}, "
        f"{budget.eval_episodes} episodes per N, deterministic actions. Each cell: mean "
        "[95% interval, clipped to the metric's range]; trained controllers: across training "
        "seeds (one mean per seed), references (ORCA, heuristic, random): across episodes "
        "(Wilson interval for episode success).", "",
        markdown_table(sweep), "",
    ]
    if returns:
        thesis = (f" Rows marked '(thesis preset)' are trained with the thesis' values at "
                  f"N={list(budget.thesis_return_agents)}."
                  if budget.thesis_return_agents and budget.preset != "thesis" else "")
        lines += ["## Return per agent when trained at N (Fig 5.3 analogue)", "",
                  f"Policies trained from scratch at each N for {budget.return_ppo_steps:,} "
                  f"agent-steps (seeds {list(budget.return_seeds)}, preset "
                  f"`{budget.preset}`) and evaluated at the same N, "
                  f"{budget.return_episodes} episodes.{thesis}", "",
                  markdown_table(returns), ""]
    lines += ["## Figures", ""] + [f"![{name}](results/{name})" for name in figures] + [""]
    lines += [
        "## Seeds", "",
        f"- Training: run seed s resets scene k with seed s + k (sb3_ext.training); "
        f"seeds {list(budget.seeds)} (sweep), {list(budget.return_seeds)} (Fig 5.3).",
        f"- Evaluation: episode i with N agents uses seed {EVAL_SEED:,} + N·{SEED_STRIDE:,}"
        " + i (mapf_experiment.sweep.episode_seed), disjoint from every training seed.",
        "- World model: collection seed "
        f"{budget.collect.seed}, autoencoder seed 0 (wm_encoder.config.TrainConfig).", "",
        "## Source", "", *source_lines(source), "",
        "## Budget", "", "```json", json.dumps(budget.to_dict(), indent=2), "```", "",
        "## Versions", "", "```json", json.dumps(versions(), indent=2), "```", "",
    ]
    return "\n".join(lines)
