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

**Executors.** The stages are waves of independent tasks
(`mapf_experiment.plan.plan_experiment`) run by an executor (`mapf_experiment.executors`):
`SerialExecutor` runs them here one after another;
`RayExecutor` runs every training and every (controller, N) evaluation as a Ray task, on this
machine or a cluster whose nodes share ``out``. Both give the same files and numbers at the
same threads per task (one by default), and so does an experiment killed and resumed: an
unfinished policy trains again from its start (`mapf_experiment.stages.train_policy`;
`mapf_experiment.reproducibility` lists what is compared).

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

**Where the rest is.** This module runs the waves and claims the folder; the plan is
`mapf_experiment.plan`, the stage runners `mapf_experiment.stages`, the results of one part
`mapf_experiment.results` (the figures, and which code wrote them:
`mapf_experiment.results_provenance`), and who a controller is and its label
`mapf_experiment.labels`.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mapf_common.files import check_confined, remove_temporaries
from mapf_common.folder_lock import holds_folder_lock
from mapf_experiment.budgets import Budget, budget_field_defaults, get_budget
from mapf_experiment.executors import Executor, SerialExecutor
from mapf_experiment.family_report import write_family_results
from mapf_experiment.plan import plan_experiment
from mapf_experiment.progress import Progress
from mapf_experiment.report import write_json
from mapf_experiment.results import write_results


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
        results = write_family_results(budget, out, rows_by_family)
    timings["write results"] = round(time.perf_counter() - start, 1)
    log(f"[{budget.name}] write results done in {timings['write results']:.1f} s")
    if executor.parallel:
        timings["whole run"] = round(time.perf_counter() - run_start, 1)
    _record_timings(out, timings)
    return results


def _read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows a task wrote to `path` (JSON)."""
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


def _record_timings(out: Path, timings: dict[str, float]) -> None:
    """Merge this run's stage times into out/timings.json (a skipped stage takes ~0 s)."""
    path = out / "timings.json"
    runs = json.loads(path.read_text(encoding="utf-8")) if path.exists() else []
    write_json(path, [*runs, timings])
