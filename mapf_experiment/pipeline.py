"""The thesis experiment end to end, resumable: world model → policies → sweep → results.

`run_experiment` runs these stages into one folder, skipping whatever a previous run of the
same budget already finished (every file is written atomically, so an interrupted stage is
simply redone or, for the resumable trainers, continued)::

    out/budget.json                          the Budget (a different one refuses to resume)
    out/world_model/data/                    wm_encoder.collect: random-policy maps (§3.2)
    out/world_model/ae_skip/, ae_noskip/     wm_encoder.training: the autoencoders (§4)
    out/world_model/encoder_skip.pt, ...     wm_encoder.export: the frozen encoders
    out/runs/<algo>_n<N>_seed<s>/            sb3_ext.training: the swept policies (N = 20)
    out/return_runs/<algo>_n<N>_seed<s>/     sb3_ext.training: the Fig 5.3 policies, one per N
    out/eval/sweep/<controller>[_seed<s>].json  per-episode rows of the generalization sweep
    out/eval/sweep/parts/<controller>_n<N>.json the rows of one N until the controller's file
                                             is assembled (then removed)
    out/eval/return/<algo>_n<N>_seed<s>.json per-episode rows of each Fig 5.3 policy at its N
    out/videos/                              episode 0 of each main variant at every N
    out/results/                             rows (CSV), summaries (CSV/JSON), figures (PNG)
    out/results/provenance.json              the code that wrote the results and trained
                                             each policy (`experiment_provenance`)
    out/results.md                           tables, figures, the configuration, seeds and
                                             source revisions
    out/timings.json                         wall time of every task (~0 when skipped), of
                                             writing the results and, with a parallel
                                             executor, of every wave and the whole run; one
                                             entry per run of `run_experiment`
    out/logs/<task>.log                      each task's output (progress bars, SB3 logs,
                                             a traceback), appended by every attempt

A budget with scenario families (``Budget.families``) has one world model, in
out/world_model/, and for each family the folders above from runs/ to results.md in
out/<family>/ (`mapf_experiment.budgets.family_budget`: the family's env option and sweep);
out/results.md and out/results/ then hold the cross-family summary and the effect of context
(`mapf_experiment.family_report`).

**Executors.** The stages are waves of independent tasks (`plan_experiment`) run by an
executor (`mapf_experiment.executors`): `SerialExecutor` runs them here one after another;
`RayExecutor` runs every training and every (controller, N) evaluation as a Ray task, on this
machine or a cluster whose nodes share ``out``. Both give the same files and numbers at the
same threads per task (one by default), and so does an experiment killed and resumed: an
unfinished policy trains again from its start (`train_policy`; `mapf_experiment.reproducibility`
lists what is compared).

**What is compared.** Swept controllers, each evaluated on ``eval_agents`` over
``eval_episodes`` episodes per N with deterministic actions and evaluation seeds disjoint
from training (`mapf_experiment.sweep`): "ippo", "mappo", "wm-mappo" (skip-connection
encoder, as in the thesis), the ablations "wm-mappo (h = 0)" (h replaced by zeros, i.e. by
the mean h, since h is normalized: `sb3_ext.latent_normalization`),
"wm-mappo (shuffled h)" (the h of another scene of the same batch) and "wm-mappo (no-skip
encoder)" (trained on the encoder of the autoencoder without skips), the `filtered_algos`
behind the safety filter ("ippo + filter", `mapf_env.safety_filter`), and the references
"orca (privileged)" (reads the true state of every robot: the ceiling of a reactive
controller), "orca (sensor-only)" (the same observations as a policy), "heuristic"
(`mapf_env.heuristic`), "heuristic + filter" and "random". Trained controllers are summarized
with one sample per training seed (the 95% interval is across seeds); the references, which
have no training seed, across episodes.

**Provenance.** A resumed experiment may hold policies trained by older code: results.md's
"Source" section and ``results/provenance.json`` say which commit wrote the results and which
commits trained the policies (`mapf_common.provenance`, read from each run's config.json), with
the dirty flag of each.

**Figures.** ``success_vs_agents.png`` (episode success, Fig 5.4 analogue),
``agent_success_vs_agents.png``, their collision-free counterparts
``collision_free_success_vs_agents.png`` and ``collision_free_agent_success_vs_agents.png``
and ``collision_rate_vs_agents.png``, ``safe_rate_vs_agents.png`` (of the controllers whose
rows hold it) (`mapf_env.metrics`; left out when the sweep rows come
from code older than those metrics), and ``return_vs_agents.png`` (mean episode return per
agent of policies trained and evaluated at each N: Fig 5.3 analogue).
"""

from __future__ import annotations

import contextlib
import json
import platform
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mapf_common.files import check_confined, remove_temporaries
from mapf_common.folder_lock import holds_folder_lock
from mapf_common.provenance import describe, provenance
from mapf_experiment.budgets import Budget, budget_field_defaults, family_budget, get_budget
from mapf_experiment.executors import Executor, SerialExecutor, Task
from mapf_experiment.figures import plot_vs_agents
from mapf_experiment.progress import Progress
from mapf_experiment.reference_controllers import FILTER_SUFFIX, PRIVILEGED_NAME, SENSOR_NAME
from mapf_experiment.report import markdown_table, write_csv, write_json, write_text
from mapf_experiment.stats import summarize
from mapf_experiment.sweep import EVAL_SEED, SEED_STRIDE
from sb3_ext.algos import uses_world_model
from sb3_ext.config import default_n_envs

WM_VARIANTS = {"skip": True, "noskip": False}  # autoencoder name -> skip connections
ZEROS, SHUFFLED, NO_SKIP = "wm-mappo (h = 0)", "wm-mappo (shuffled h)", \
    "wm-mappo (no-skip encoder)"
PROVENANCE_FILE = "provenance.json"  # in out/results/


@holds_folder_lock("out_dir")  # one experiment per folder; stages lock their own sub-folders
def run_experiment(budget: Budget | str, out_dir: str | Path, *, progress: bool = True,
                   log: Callable[[str], None] = print, executor: Executor | None = None
                   ) -> Path:
    """Run (or finish) the experiment of `budget` (a `Budget` or its name) in `out_dir`.

    The work is four waves of independent tasks (`plan_experiment`), each run by `executor`
    (`mapf_experiment.executors`; default `SerialExecutor`: here, one after another) and each
    waiting for the one before: collect the world-model data; train the autoencoders and,
    beside them, the policies that need no encoder (IPPO, MAPPO); train the WM-MAPPO
    policies; evaluate every (controller, N). The autoencoders come first in their wave, so
    with two slots the IPPO/MAPPO runs fill the slot that the shorter autoencoder frees. Then
    this process assembles the per-controller files and writes the results. `log` gets one
    progress line whenever a task starts or ends; the tasks' own output goes to
    out/logs/<task>.log. Returns results.md.

    ValueError (before any work) for an unknown budget name or a folder holding another
    budget's experiment.
    """
    budget = get_budget(budget) if isinstance(budget, str) else budget
    out = Path(out_dir)
    executor = SerialExecutor() if executor is None else executor
    executor.connect()
    _claim_folder(out, budget)
    remove_temporaries(out)  # a killed run's half-written videos, rows, results (no task runs)
    plan = plan_experiment(budget, out, progress)
    tracker = Progress(budget.name, sum(len(tasks) for _, tasks in plan.waves), log)
    timings: dict[str, float] = {}
    run_start = time.perf_counter()
    for number, (wave, tasks) in enumerate(plan.waves, 1):
        wave_start = time.perf_counter()
        for task, (_, seconds) in zip(tasks, executor.run(tasks, tracker), strict=True):
            timings[task.name] = round(seconds, 1)
        if executor.parallel:
            timings[f"wave {number}: {wave}"] = round(time.perf_counter() - wave_start, 1)
    log(f"[{budget.name}] write results ...")
    start = time.perf_counter()
    rows_by_family = {}
    for family, part in zip(budget.families or ("",), plan.parts, strict=True):
        sweep_rows = [row for path, parts in part.sweep_files for row in _assemble(path, parts)]
        return_rows = [row for path in part.return_files for row in _read_rows(path)]
        results = write_results(part.budget, part.root, sweep_rows, return_rows,
                                runs=[*part.runs.values(), *part.return_runs.values()],
                                curves=part.return_runs)
        rows_by_family[family] = sweep_rows
    if budget.families:
        from mapf_experiment.family_report import write_family_results

        results = write_family_results(budget, out, rows_by_family)
    timings["write results"] = round(time.perf_counter() - start, 1)
    log(f"[{budget.name}] write results done in {timings['write results']:.1f} s")
    if executor.parallel:
        timings["whole run"] = round(time.perf_counter() - run_start, 1)
    _record_timings(out, timings)
    return results


@dataclass
class ExperimentPart:
    """The policies of one experiment and where their results land (`plan_experiment`).

    A budget without families has one part, the whole experiment in ``out``; a budget with
    families has one per family, in ``out/<family>`` (`mapf_experiment.budgets.family_budget`).

    Attributes:
        budget: the part's budget (the family's, for a family).
        root: the part's folder: runs/, return_runs/, eval/, videos/, results/, results.md.
        runs: the swept policies' run folders by (label, training seed).
        return_runs: the Fig 5.3 run folders by (label, N, training seed).
        sweep_files: each swept controller's rows file (eval/sweep/<controller>.json) with its
            per-N parts (eval/sweep/parts/<controller>_n<N>.json, in eval_agents order).
        return_files: each Fig 5.3 policy's rows file.
    """

    budget: Budget
    root: Path
    runs: dict[tuple[str, int], Path]
    return_runs: dict[tuple[str, int, int], Path]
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
        return Task(name, function, args, logs / f"{_slug(name)}.log", kwargs)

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
    runs: dict[tuple[str, int], Path] = {}

    def train(name: str, label: str, seed: int, root: Path, algo: str,
              n_agents: int | tuple[int, ...], steps: int, preset: str | None = None) -> Path:
        needs_encoder = algo == NO_SKIP or uses_world_model(algo)
        (tasks.on_encoders if needs_encoder else tasks.encoder_free).append(task(
            name, train_policy, budget, root, algo, n_agents, seed, steps, encoders, progress,
            preset=preset))
        return policy_dir(budget, root, algo, n_agents, seed, preset)

    for seed in budget.seeds:
        for algo in (*budget.algos, NO_SKIP) if budget.ablations else budget.algos:
            runs[algo, seed] = train(f"train {algo} N={budget.train_agents} seed {seed}", algo,
                                     seed, out / "runs", algo, budget.train_agents,
                                     budget.ppo_steps)
        for algo in budget.trained_mixed:
            label = mixed_label(algo, budget.mixed_agents)
            runs[label, seed] = train(f"train {label} seed {seed}", label, seed, out / "runs",
                                      algo, budget.mixed_agents, budget.ppo_steps)
    return_runs: dict[tuple[str, int, int], Path] = {}
    for preset, agent_counts in return_plan(budget):
        for n_agents in agent_counts:
            for seed in budget.return_seeds:
                for algo in budget.algos:
                    label = return_label(algo, preset, budget)
                    reuse = runs.get((algo, seed)) if preset == budget.preset else None
                    if n_agents == budget.train_agents and reuse is not None \
                            and budget.return_ppo_steps == budget.ppo_steps:
                        return_runs[label, n_agents, seed] = reuse
                        continue
                    return_runs[label, n_agents, seed] = train(
                        f"train {label} N={n_agents} seed {seed} (Fig 5.3)", label, seed,
                        out / "return_runs", algo, n_agents, budget.return_ppo_steps, preset)

    sweep_files = []
    for label, spec, h_mode, seed, filtered in sweep_controllers(budget, runs):
        name = f"{_slug(label)}{_seed_suffix(seed)}"
        parts = [out / "eval" / "sweep" / "parts" / f"{name}_n{n}.json"
                 for n in budget.eval_agents]
        sweep_files.append((out / "eval" / "sweep" / f"{name}.json", parts))
        if sweep_files[-1][0].exists():
            continue
        videos = out / "videos" if label in budget.algos and seed == budget.seeds[0] else None
        encoder = encoders.get("noskip" if label == NO_SKIP else "skip")
        tasks.evaluations += [
            task(f"evaluate {label}" + ("" if seed is None else f" seed {seed}") + f" N={n}",
                 evaluate_cached, part, spec, label, h_mode, seed, budget, (n,), videos=videos,
                 encoder=encoder, filtered=filtered)
            for n, part in zip(budget.eval_agents, parts, strict=True)]
    return_files = []
    for (label, n_agents, seed), run_dir in return_runs.items():
        path = out / "eval" / "return" / f"{_slug(label)}_n{n_agents}_seed{seed}.json"
        return_files.append(path)
        if not path.exists():
            tasks.evaluations.append(task(
                f"evaluate {label} N={n_agents} seed {seed} (Fig 5.3)", evaluate_cached,
                path, run_dir, label, "real", seed, budget, (n_agents,),
                episodes=budget.return_episodes, encoder=encoders["skip"]))
    return ExperimentPart(budget, out, runs, return_runs, sweep_files, return_files), tasks


def _read_rows(path: Path) -> list[dict[str, Any]]:
    return json.loads(path.read_text(encoding="utf-8"))


def _assemble(path: Path, parts: list[Path]) -> list[dict[str, Any]]:
    """A swept controller's rows: its file, or (first written from) its per-N parts.

    The parts are removed once the controller's file holds their rows.
    """
    if path.exists():
        return _read_rows(path)
    rows = [row for part in parts for row in _read_rows(part)]
    write_json(path, rows)
    for part in parts:
        check_confined(part)  # never delete through a symlink leading out of the folder
        part.unlink()
    with contextlib.suppress(OSError):  # the last controller's parts leave it empty
        parts[0].parent.rmdir()
    return rows


def mixed_label(algo: str, agent_counts: tuple[int, ...]) -> str:
    """The controller label of `algo` trained on a mixed crowd: "wm-mappo (mixed 10/20/40)"."""
    return f"{algo} (mixed {'/'.join(str(n) for n in agent_counts)})"


def context_label(algo: str, h_mode: str) -> str:
    """The label of `algo` evaluated with its context ablated: "wm-local (context = 0)"."""
    return f"{algo} ({'context = 0' if h_mode == 'zeros' else 'shuffled context'})"


def return_label(algo: str, preset: str, budget: Budget) -> str:
    """A Fig 5.3 policy's label: the algo for the budget's preset, else "ippo (thesis preset)"."""
    return algo if preset == budget.preset else f"{algo} ({preset} preset)"


def return_plan(budget: Budget) -> list[tuple[str, tuple[int, ...]]]:
    """(preset, agent counts) of the Fig 5.3 policies: the budget's, then the thesis extras."""
    plan = [(budget.preset, budget.return_agents)]
    if budget.thesis_return_agents and budget.preset != "thesis":
        plan.append(("thesis", budget.thesis_return_agents))
    return plan


def _claim_folder(out: Path, budget: Budget) -> None:
    """Write out/budget.json, or check that the one there is this budget.

    A field the stored budget lacks (it was written before the field existed) counts as its
    default, so an older experiment of an unchanged budget still resumes.
    """
    out.mkdir(parents=True, exist_ok=True)
    path = out / "budget.json"
    wanted = json.loads(json.dumps(budget.to_dict()))
    if path.exists():
        stored = {**budget_field_defaults(),
                  **json.loads(path.read_text(encoding="utf-8"))}
        if stored != wanted:
            changed = sorted(k for k in wanted if stored.get(k) != wanted[k])
            raise ValueError(f"{out} holds an experiment of another budget "
                             f"({stored.get('name')!r}; differs in {changed}); choose "
                             "another folder")
        return
    write_json(path, wanted)


def collect_maps(budget: Budget, out: Path, progress: bool) -> Path:
    """The world-model data (`wm_encoder.collect`, itself resumable)."""
    import dataclasses

    from wm_encoder.collect import collect

    root = out / "world_model" / "data"
    config = dataclasses.replace(budget.collect,
                                 env_options={**budget.collect.env_options, **budget.env_options})
    collect(config, root, progress=progress)
    return root


def encoder_path(out: Path, variant: str) -> Path:
    """The frozen encoder file of autoencoder `variant` ("skip", "noskip") of experiment `out`."""
    return out / "world_model" / f"encoder_{variant}.pt"


def train_world_model(budget: Budget, out: Path, data: Path, variant: str,
                      progress: bool) -> Path:
    """Train (or finish) one autoencoder and export its frozen encoder; the encoder file."""
    from wm_encoder.config import ModelConfig, TrainConfig
    from wm_encoder.export import export_encoder
    from wm_encoder.training import train_on_dataset

    encoder_file = encoder_path(out, variant)
    if encoder_file.exists():
        return encoder_file
    steps = budget.autoencoder_steps
    resolution = budget.env_options.get("map_resolution", ModelConfig().map_size)
    model_config = ModelConfig(map_size=resolution, skip_connections=WM_VARIANTS[variant])
    train_config = TrainConfig(steps=steps, batch_size=budget.autoencoder_batch,
                               eval_every=max(1, steps // 10), checkpoint_every=steps,
                               figure_steps=(), device="auto")
    ae_dir = out / "world_model" / f"ae_{variant}"
    train_on_dataset(model_config, train_config, data, ae_dir, progress=progress)
    return export_encoder(ae_dir / "checkpoint.pt", encoder_file)


def scenes_for(budget: Budget, n_agents: int | tuple[int, ...]) -> int:
    """Scenes per vec env at `n_agents`: ``n_envs`` at ``train_agents``, fewer for larger N.

    `sb3_ext.config.default_n_envs`, the rule of ``mapf-train`` and `PPOConfig`, with the
    budget's ``n_envs · train_agents`` robots per step: every PPO update sees about the same
    number of agents, and a fixed agent-step budget gives about the same number of updates at
    every N. A mixed crowd (a tuple of counts, one scene of each in turn) gets whole rounds of
    its counts: 10/20/40 with 8 scenes of 20 (160 robots) gets 2 rounds, 6 scenes, 140 robots.
    """
    return default_n_envs(n_agents, budget.n_envs * budget.train_agents)


def run_name(algo: str, n_agents: int | tuple[int, ...], seed: int, preset: str = "") -> str:
    """A run folder's name: "ippo_n40_seed0", "ippo_mix10-20-40_seed0", "ippo_n40_seed0_thesis"."""
    crowd = f"mix{'-'.join(map(str, n_agents))}" if isinstance(n_agents, tuple) \
        else f"n{n_agents}"
    return f"{_slug(algo)}_{crowd}_seed{seed}" + (f"_{preset}" if preset else "")


def policy_dir(budget: Budget, root: Path, algo: str, n_agents: int | tuple[int, ...],
               seed: int, preset: str | None = None) -> Path:
    """The run folder `train_policy` trains into (named by `run_name`)."""
    preset = budget.preset if preset is None else preset
    return root / run_name(algo, n_agents, seed, "" if preset == budget.preset else preset)


def train_policy(budget: Budget, root: Path, algo: str, n_agents: int | tuple[int, ...],
                 seed: int, steps: int, encoders: dict[str, Path], progress: bool,
                 preset: str | None = None) -> Path:
    """Train (or finish) one PPO run with `sb3_ext.training`; its run folder.

    `algo` is "ippo", "mappo", "wm-mappo" (skip encoder) or `NO_SKIP` (WM-MAPPO on the
    no-skip encoder); `n_agents` one robot count or a mixed crowd (a tuple); `preset` the
    recipe (`sb3_ext.presets`; None: the budget's). The run has `scenes_for` scenes. A run
    whose model.zip already has `steps` is not touched; an unfinished one (the experiment or
    its worker was killed) trains again from its start (`sb3_ext.training.restart_run`), so
    that the results do not depend on where it was interrupted.
    """
    from sb3_ext.config import preset_config
    from sb3_ext.runs import MODEL_FILE, model_timesteps
    from sb3_ext.training import restart_run, train

    preset = budget.preset if preset is None else preset
    encoder = encoders["noskip"] if algo == NO_SKIP else encoders["skip"]
    ppo_algo = "wm-mappo" if algo == NO_SKIP else algo
    run_dir = policy_dir(budget, root, algo, n_agents, seed, preset)
    model = run_dir / MODEL_FILE
    if model.exists() and model_timesteps(model) >= steps:
        return run_dir
    config = preset_config(
        preset, algo=ppo_algo, n_agents=n_agents, total_steps=steps, seed=seed,
        encoder_path=str(encoder.resolve()) if uses_world_model(ppo_algo) else None,
        n_envs=scenes_for(budget, n_agents), env_options=dict(budget.env_options),
        checkpoint_every=max(steps // 4, 1))
    if run_dir.is_dir():  # interrupted: again from the start, as if never interrupted
        restart_run(run_dir)
    train(config, run_dir, progress_bar=progress)
    return run_dir


SweptController = tuple[str, str, str, int | None, bool]
"""(label, controller spec, h_mode, training seed, behind the safety filter)."""


def sweep_controllers(budget: Budget, runs: dict[tuple[str, int], Path]
                      ) -> list[SweptController]:
    """(label, controller spec, h_mode, training seed, filtered) of every swept controller.

    The trained variants and their ablations, the `Budget.filtered_algos` behind the safety
    filter, and the references: ORCA (privileged and sensor-only), the heuristic raw and
    filtered, random.
    """
    controllers: list[SweptController] = []
    for seed in budget.seeds:
        controllers += [(algo, str(runs[algo, seed]), "real", seed, False)
                        for algo in budget.algos]
        controllers += [(label, str(runs[label, seed]), "real", seed, False) for label in
                        (mixed_label(algo, budget.mixed_agents) for algo in budget.trained_mixed)]
        for algo in budget.context_ablations:
            controllers += [(context_label(algo, h_mode), str(runs[algo, seed]), h_mode, seed,
                             False) for h_mode in ("zeros", "shuffled")]
        if budget.ablations:
            wm = str(runs["wm-mappo", seed])
            controllers += [(ZEROS, wm, "zeros", seed, False),
                            (SHUFFLED, wm, "shuffled", seed, False),
                            (NO_SKIP, str(runs[NO_SKIP, seed]), "real", seed, False)]
        controllers += [(filtered_label(algo), str(runs[algo, seed]), "real", seed, True)
                        for algo in budget.filtered_algos if algo in budget.algos]
    return [*controllers, (PRIVILEGED_NAME, "orca", "real", None, False),
            (SENSOR_NAME, "orca-sensor", "real", None, False),
            ("heuristic", "heuristic", "real", None, False),
            (filtered_label("heuristic"), "heuristic", "real", None, True),
            ("random", "random", "real", None, False)]


def filtered_label(label: str) -> str:
    """The label of a controller behind the safety filter: "ippo + filter"."""
    return f"{label}{FILTER_SUFFIX}"


def evaluate_cached(path: Path, spec: str | Path, label: str, h_mode: str, seed: int | None,
                    budget: Budget, agent_counts: tuple[int, ...],
                    videos: Path | None = None, episodes: int | None = None,
                    encoder: Path | None = None, filtered: bool = False
                    ) -> list[dict[str, Any]]:
    """The sweep rows of one controller, cached at `path`.

    They are read from `path` if a previous run wrote them, else evaluated
    (`mapf_experiment.sweep.evaluate_sweep`, `episodes` per N, the budget's eval_episodes by
    default) and written there. A world-model run loads `encoder` (this experiment's own
    encoder file; None: the path its config.json recorded), so that an experiment folder
    copied elsewhere (`mapf_experiment.snapshot`) still evaluates. `filtered` puts the
    controller behind the safety filter.
    """
    if path.exists():
        return json.loads(path.read_text(encoding="utf-8"))
    from mapf_experiment.controllers import controller_from_spec, observation_options
    from mapf_experiment.sweep import evaluate_sweep

    controller = controller_from_spec(str(spec), h_mode=h_mode, name=label,
                                      env_options=budget.env_options, encoder_path=encoder,
                                      filtered=filtered)
    rows = evaluate_sweep(controller, agent_counts, episodes or budget.eval_episodes,
                          env_options={**budget.env_options, **observation_options(controller)},
                          video_dir=videos, video_episodes=(0,) if videos else (),
                          extra={"train_seed": seed, "h_mode": h_mode})
    write_json(path, rows)
    return rows


def experiment_provenance(out: Path, runs: Iterable[Path] = ()) -> dict[str, Any]:
    """The code behind an experiment's results: the provenance of this process and of each run.

    ``{"results": provenance of this process, "runs": [{"run": folder relative to out,
    "provenance": ..., "resumes": [...]}, ...]}``, the runs' entries read from their config.json
    (None where not recorded: a run trained by a version that did not record it, or no readable
    config.json).
    """
    entries = []
    for run_dir in sorted({Path(run) for run in runs}):
        try:
            data = json.loads((run_dir / "config.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            data = {}
        resumes = data.get("resumes") if isinstance(data, dict) else None
        name = run_dir.relative_to(out) if run_dir.is_relative_to(out) else run_dir
        entries.append({"run": str(name), "provenance": data.get("provenance"),
                        "resumes": [r.get("provenance") for r in resumes or []
                                    if isinstance(r, dict)]})
    return {"results": provenance(), "runs": entries}


def source_lines(record: dict[str, Any] | None) -> list[str]:
    """Markdown list items saying which code wrote the results and trained the policies.

    `record` is `experiment_provenance`'s record (None: not recorded).
    """
    if not isinstance(record, dict):
        return ["- Source revision: not recorded (these results were written before the "
                "commit and dirty flag were recorded; see Versions)."]
    lines = [f"- Results written by {describe(record.get('results'))}."]
    counts: dict[str, int] = {}
    for run in record.get("runs") or []:
        for segment in [run.get("provenance"), *(run.get("resumes") or [])]:
            text = f"trained by {describe(segment)}" if isinstance(segment, dict) else \
                "trained by a version that did not record its source revision"
            counts[text] = counts.get(text, 0) + 1
    lines += [f"- Policies {text}: {n} training segment{'s' * (n != 1)}."
              for text, n in sorted(counts.items())]
    return lines


def write_results(budget: Budget, out: Path, sweep_rows: list[dict[str, Any]],
                  return_rows: list[dict[str, Any]], runs: Iterable[Path] = (),
                  curves: dict[tuple[str, int, int], Path] | None = None) -> Path:
    """Rows, summaries, figures, provenance.json and results.md (always rewritten: cheap).

    `runs` are the trained run folders, whose provenance is gathered; `curves` the Fig 5.3
    runs by (label, N, seed), whose diagnostics give the learning-curve figures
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


def learning_figures(budget: Budget, results: Path, curves: dict[tuple[str, int, int], Path]
                     ) -> dict[str, Path]:
    """Per variant: learning curves at every N, and a diagnosis figure of the thesis preset.

    ``learning_<algo>.png``: agent success and return per agent of the training episodes vs
    agent-steps, one line per N (first training seed; the thesis-preset runs dashed).
    ``diagnosis_<algo>.png`` (when the budget has thesis-preset runs): the reward terms,
    contacts, mean force, log-std, advantage scale and explained variance of the thesis
    preset's runs next to the budget preset's at the same N. Runs without a diagnostics.csv
    (trained before it existed) are left out.
    """
    from mapf_experiment.training_curves import plot_training_curves
    from sb3_ext.diagnostics_file import DIAGNOSTICS_FILE

    seed = budget.return_seeds[0] if budget.return_seeds else None
    figures: dict[str, Path] = {}
    for algo in budget.algos:
        thesis_label = return_label(algo, "thesis", budget)
        runs = {(label, n): run / DIAGNOSTICS_FILE for (label, n, s), run in curves.items()
                if s == seed and (run / DIAGNOSTICS_FILE).exists()}
        mine = {n: path for (label, n), path in sorted(runs.items()) if label == algo}
        theirs = {n: path for (label, n), path in sorted(runs.items())
                  if label == thesis_label != algo}  # none when the budget's preset is thesis
        if not mine:
            continue
        name = f"learning_{_slug(algo)}.png"
        figures[name] = plot_training_curves(
            [_curve(n, path, False) for n, path in mine.items()]
            + [_curve(n, path, True) for n, path in theirs.items()],
            LEARNING_METRICS, results / name,
            title=f"{algo}: training episodes while training at N ({budget.preset} preset)")
        compared = [n for n in theirs if n in mine]
        if compared:
            name = f"diagnosis_{_slug(algo)}.png"
            figures[name] = plot_training_curves(
                [curve for n in compared
                 for curve in (_curve(n, theirs[n], True), _curve(n, mine[n], False))],
                DIAGNOSIS_METRICS, results / name, columns=4,
                title=f"{algo}: what training does, thesis preset (dashed) vs "
                      f"{budget.preset}")
    return figures


def _curve(n_agents: int, path: Path, thesis: bool) -> Any:
    """One line of a learning figure: "N=40", dashed and marked for a thesis-preset run."""
    from mapf_experiment.training_curves import Curve

    return Curve(f"N={n_agents}" + (" (thesis preset)" if thesis else ""), path, dashed=thesis)


def results_markdown(budget: Budget, out: Path, sweep: list[dict[str, Any]],
                     returns: list[dict[str, Any]], figures: dict[str, Path],
                     source: dict[str, Any] | None = None) -> str:
    """The text of results.md: what was run, the tables and the figures.

    What was run is the budget, seeds, source revisions and versions. `source` is
    `experiment_provenance`'s record.
    """
    from sb3_ext.runs import versions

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


def _record_timings(out: Path, timings: dict[str, float]) -> None:
    """Merge this run's stage times into out/timings.json (a skipped stage takes ~0 s)."""
    path = out / "timings.json"
    runs = json.loads(path.read_text(encoding="utf-8")) if path.exists() else []
    write_json(path, [*runs, timings])


def _seed_suffix(seed: int | None) -> str:
    """"_seed<s>" for a trained controller's file, "" for the references."""
    return "" if seed is None else f"_seed{seed}"


def _slug(label: str) -> str:
    """A file-name form of a controller label: "wm-mappo (h = 0)" → "wm-mappo_h_0"."""
    cleaned = "".join(c if c.isalnum() or c in "-_" else "_" for c in label)
    return "_".join(part for part in cleaned.split("_") if part)
