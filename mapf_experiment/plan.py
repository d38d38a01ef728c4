"""The plan of an experiment: which policies to train, what to evaluate, in waves of tasks.

`plan_experiment` turns a budget into four waves of independent `Task` s (the stage runners
of `mapf_experiment.stages`) and the parts whose results are written afterwards
(`mapf_experiment.pipeline.run_experiment` runs both). Runs and evaluations are keyed by
`mapf_experiment.labels.ControllerId`; labels appear only in task names and file names.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from mapf_experiment.budgets import Budget, family_budget
from mapf_experiment.executors import Task
from mapf_experiment.labels import ControllerId, rows_name, slug
from mapf_experiment.stages import (
    WM_VARIANTS,
    collect_maps,
    encoder_path,
    evaluate_cached,
    run_name,
    train_policy,
    train_world_model,
)

RunKey = tuple[ControllerId, int]
"""A swept policy: (its trained controller, training seed)."""

ReturnKey = tuple[ControllerId, int, int]
"""A Fig 5.3 policy: (its trained controller, N, training seed)."""

REFERENCES = (ControllerId("orca"), ControllerId("orca-sensor"), ControllerId("heuristic"),
              ControllerId("heuristic", filtered=True), ControllerId("random"))
"""The references of every sweep (their spec is their algo): ORCA privileged and
sensor-only, the heuristic raw and behind the safety filter, random."""


@dataclass
class ExperimentPart:
    """The policies of one experiment and where their results land (`plan_experiment`).

    A budget without families has one part, the whole experiment in ``out``; a budget with
    families has one per family, in ``out/<family>`` (`mapf_experiment.budgets.family_budget`).

    Attributes:
        budget: the part's budget (the family's, for a family).
        root: the part's folder: runs/, return_runs/, eval/, videos/, results/, results.md.
        runs: the swept policies' run folders by (controller, training seed).
        return_runs: the Fig 5.3 run folders by (controller, N, training seed).
        sweep_files: each swept controller's rows file (eval/sweep/<controller>.json) with its
            per-N parts (eval/sweep/parts/<controller>_n<N>.json, in eval_agents order).
        return_files: each Fig 5.3 policy's rows file.
    """

    budget: Budget
    root: Path
    runs: dict[RunKey, Path]
    return_runs: dict[ReturnKey, Path]
    sweep_files: list[tuple[Path, list[Path]]]
    return_files: list[Path]


@dataclass
class ExperimentPlan:
    """The tasks of an experiment, in waves, and its parts (`plan_experiment`).

    Attributes:
        waves: (name, tasks) in order; a wave's tasks only need the waves before it.
        parts: one `ExperimentPart` per results folder (one, or one per family).
    """

    waves: list[tuple[str, list[Task]]]
    parts: list[ExperimentPart]


@dataclass
class _PartTasks:
    """The tasks of one part, by the wave they belong to."""

    encoder_free: list[Task]
    on_encoders: list[Task]
    evaluations: list[Task]


class SweptController(NamedTuple):
    """One controller of the generalization sweep (`sweep_controllers`).

    Attributes:
        controller: who it is (its label names its rows).
        spec: what `mapf_experiment.controllers.controller_from_spec` builds it from: a run
            folder, or a reference's name.
        seed: the training seed (None for a reference).
    """

    controller: ControllerId
    spec: str
    seed: int | None


def plan_experiment(budget: Budget, out: Path, progress: bool) -> ExperimentPlan:
    """Every task of the experiment, in four waves (see `run_experiment`).

    Each task skips what it finds finished (a complete model.zip, an encoder file, a rows
    file), so a resumed experiment's finished tasks return at once. An evaluation whose
    per-controller file exists gets no tasks at all: that file is read as it is. The sweep of
    one controller is one task per N (the rows of one N do not depend on the other N:
    `mapf_experiment.sweep.episode_seed` seeds per N and episode), each cached in its part
    file until the controller's file is assembled. A budget with families gets the world
    model once, in out/world_model, and each family's policies and sweep in out/<family>.
    """
    logs = out / "logs"

    def task(name: str, function: Callable[..., Any], *args: Any, **kwargs: Any) -> Task:
        return Task(name, function, args, logs / f"{slug(name)}.log", kwargs)

    data = out / "world_model" / "data"
    variants = WM_VARIANTS if budget.ablations else {"skip": True}
    encoders = {variant: encoder_path(out, variant) for variant in variants}
    sections = [(family_budget(budget, family), out / family, f"{family}: ")
                for family in budget.families] or [(budget, out, "")]
    parts, tasks = [], _PartTasks([], [], [])
    for part_budget, root, prefix in sections:
        part, part_tasks = _plan_part(part_budget, root, encoders, progress,
                                      lambda name, *a, p=prefix, **k: task(p + name, *a, **k))
        parts.append(part)
        for wave in ("encoder_free", "on_encoders", "evaluations"):
            getattr(tasks, wave).extend(getattr(part_tasks, wave))
    waves = [
        ("collect world-model data", [task("collect world-model data", collect_maps, budget,
                                           out, progress)]),
        ("train autoencoders and encoder-free policies",
         [*(task(f"train autoencoder ({variant})", train_world_model, budget, out, data,
                 variant, progress) for variant in variants), *tasks.encoder_free]),
        ("train world-model policies", tasks.on_encoders),
        ("evaluate", tasks.evaluations),
    ]
    return ExperimentPlan([wave for wave in waves if wave[1]], parts)


def _plan_part(budget: Budget, out: Path, encoders: dict[str, Path], progress: bool,
               task: Callable[..., Task]) -> tuple[ExperimentPart, _PartTasks]:
    """The trainings and evaluations of one part (`plan_experiment`), rooted at `out`."""
    tasks = _PartTasks([], [], [])

    def train(name: str, controller: ControllerId, seed: int, root: Path,
              n_agents: int | tuple[int, ...], steps: int) -> Path:
        run_dir = root / run_name(controller, n_agents, seed)
        (tasks.on_encoders if controller.needs_encoder else tasks.encoder_free).append(task(
            name, train_policy, budget, run_dir, controller, n_agents, seed, steps, encoders,
            progress))
        return run_dir

    runs: dict[RunKey, Path] = {}
    for seed in budget.seeds:
        for controller in trained_controllers(budget):
            n_agents = controller.crowd or budget.train_agents
            count = "" if controller.crowd else f" N={budget.train_agents}"
            runs[controller, seed] = train(f"train {controller.label}{count} seed {seed}",
                                           controller, seed, out / "runs", n_agents,
                                           budget.ppo_steps)
    return_runs: dict[ReturnKey, Path] = {}
    for preset, agent_counts in return_plan(budget):
        for n_agents in agent_counts:
            for seed in budget.return_seeds:
                for algo in budget.algos:
                    controller = ControllerId(algo, preset=preset)
                    reuse = runs.get((ControllerId(algo), seed)) if not preset else None
                    if (n_agents == budget.train_agents and reuse is not None
                            and budget.return_ppo_steps == budget.ppo_steps):
                        return_runs[controller, n_agents, seed] = reuse
                        continue
                    return_runs[controller, n_agents, seed] = train(
                        f"train {controller.label} N={n_agents} seed {seed} (Fig 5.3)",
                        controller, seed, out / "return_runs", n_agents,
                        budget.return_ppo_steps)

    sweep_files = []
    for controller, spec, seed in sweep_controllers(budget, runs):
        name = rows_name(controller.label, seed)
        parts = [out / "eval" / "sweep" / "parts" / f"{name}_n{n}.json"
                 for n in budget.eval_agents]
        sweep_files.append((out / "eval" / "sweep" / f"{name}.json", parts))
        if sweep_files[-1][0].exists():
            continue
        plain = controller == ControllerId(controller.algo) and controller.algo in budget.algos
        videos = out / "videos" if plain and seed == budget.seeds[0] else None
        encoder = encoders.get(controller.encoder)
        tasks.evaluations += [
            task(f"evaluate {controller.label}" + ("" if seed is None else f" seed {seed}")
                 + f" N={n}", evaluate_cached, part, spec, controller, seed, budget, (n,),
                 videos=videos, encoder=encoder)
            for n, part in zip(budget.eval_agents, parts, strict=True)]
    return_files = []
    for (controller, n_agents, seed), run_dir in return_runs.items():
        path = out / "eval" / "return" / f"{slug(controller.label)}_n{n_agents}_seed{seed}.json"
        return_files.append(path)
        if not path.exists():
            tasks.evaluations.append(task(
                f"evaluate {controller.label} N={n_agents} seed {seed} (Fig 5.3)",
                evaluate_cached, path, run_dir, controller, seed, budget, (n_agents,),
                episodes=budget.return_episodes, encoder=encoders["skip"]))
    return ExperimentPart(budget, out, runs, return_runs, sweep_files, return_files), tasks


def trained_controllers(budget: Budget) -> list[ControllerId]:
    """The swept policies of one training seed: the variants, the no-skip ablation, the mixes."""
    controllers = [ControllerId(algo) for algo in budget.algos]
    if budget.ablations:
        controllers.append(ControllerId("wm-mappo", encoder="noskip"))
    return controllers + [ControllerId(algo, crowd=budget.mixed_agents)
                          for algo in budget.trained_mixed]


def return_plan(budget: Budget) -> list[tuple[str, tuple[int, ...]]]:
    """(preset, agent counts) of the Fig 5.3 policies: the budget's (""), then the thesis extras."""
    plan = [("", budget.return_agents)]
    if budget.thesis_return_agents and budget.preset != "thesis":
        plan.append(("thesis", budget.thesis_return_agents))
    return plan


def sweep_controllers(budget: Budget, runs: dict[RunKey, Path]) -> list[SweptController]:
    """Every swept controller, in the order of the rows.

    Per training seed: the trained variants, their mixes, the context ablations, the thesis'
    WM-MAPPO ablations (``Budget.ablations``), the `Budget.filtered_algos` behind the safety
    filter; then the `REFERENCES`. A controller listed twice (wm-mappo both in the ablations
    and in ``context_ablations``) is swept once.
    """
    controllers: list[SweptController] = []
    for seed in budget.seeds:
        plain = [ControllerId(algo) for algo in budget.algos]
        evaluated = [*plain, *(ControllerId(algo, crowd=budget.mixed_agents)
                               for algo in budget.trained_mixed)]
        evaluated += [ControllerId(algo, h_mode=h_mode) for algo in budget.context_ablations
                      for h_mode in ("zeros", "shuffled")]
        if budget.ablations:
            evaluated += [ControllerId("wm-mappo", h_mode="zeros"),
                          ControllerId("wm-mappo", h_mode="shuffled"),
                          ControllerId("wm-mappo", encoder="noskip")]
        evaluated += [ControllerId(algo, filtered=True) for algo in budget.filtered_algos
                      if algo in budget.algos]
        controllers += [SweptController(c, str(runs[c.trained, seed]), seed)
                        for c in dict.fromkeys(evaluated)]
    return [*controllers, *(SweptController(c, c.algo, None) for c in REFERENCES)]
