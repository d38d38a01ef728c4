"""Command lines: ``mapf-eval`` (one controller's sweep) and ``mapf-experiment`` (the pipeline).

    mapf-eval runs/wm --agents 20 40 60 80 100 --episodes 128 --out eval/wm
    mapf-eval heuristic --out eval/heuristic
    mapf-eval heuristic --agents 20 --episodes 4                   # the table only, no files
    mapf-eval orca --out eval/orca                                 # privileged ORCA
    mapf-eval runs/ippo --filter --out eval/ippo                   # + the safety filter
    mapf-eval runs/wm --h-mode zeros --out eval/wm-zeros          # world-model ablation
    mapf-experiment --budget cpu --out experiments/cpu             # resumable
    mapf-experiment --budget cpu --out experiments/cpu --executor ray   # tasks in parallel

``mapf-eval`` prints the markdown summary table; with ``--out`` it also writes ``rows.csv`` and
``rows.json`` (one row per episode), ``summary.csv`` / ``summary.json`` (per N: mean and 95%
interval of every metric across episodes) and ``summary.md`` (the table). Without ``--out`` it
writes nothing (``--videos`` then is an error). While it runs, a progress line per batch of
episodes goes to stderr (``mapf-eval: heuristic N=20: 8/128 episodes, 1.2 s`` ... ``mapf-eval:
heuristic N=20 done (128 episodes, 19.0 s)``) unless ``--quiet``; stdout holds only the table.
Bad input (an unknown model file, a model whose layout does not fit the env options, an N that
cannot be spawned, an ``--out`` that is a file, a device or not writable, or that another
writer holds) is reported before any episode runs. Both commands follow the shared error
contract (`mapf_common.command_line`): one ``prog: error: ...`` line on stderr and exit status 2,
a missing extra included. Each holds its output folder's writer lock (`mapf_common.folder_lock`)
while it writes there.

Every row and summary row of ``mapf-eval`` also records the ``scenario`` family played and
the code's ``commit``, and ``provenance.json`` the whole record (`mapf_experiment.eval_origin`:
a trained run plays the family it was trained on unless ``--env-option scenario=...`` says
otherwise, with a warning).

``mapf-experiment --executor ray`` runs each training and evaluation unit as a Ray task
(`mapf_experiment.executors`) on a local Ray or, with ``--ray-address``, on a cluster whose
nodes all see ``--out`` (shared storage: the tasks write their run folders there). Without Ray
installed it names the "distributed" extra; an unreachable address is an error within about
30 s; the results are those of ``--executor serial`` at the same ``--cpus-per-task``.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Sequence

from mapf_common.command_line import Extra, command, parse_env_options, require_modules
from mapf_common.folder_lock import folder_lock
from mapf_experiment.batch_controller import H_MODES
from mapf_experiment.budgets import BUDGETS
from mapf_experiment.executors import Executor, RayExecutor, SerialExecutor
from mapf_experiment.sweep import AGENT_COUNTS, EVAL_SEED
from sb3_ext.cli import RL
from wm_encoder.cli import WORLD_MODEL

DISTRIBUTED = Extra("distributed", ("ray",))
"""The ``distributed`` extra (pyproject.toml): Ray, for ``--executor ray``."""


def eval_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mapf-eval``."""
    parser = argparse.ArgumentParser(
        prog="mapf-eval", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Evaluate a trained run, the heuristic controller or random actions on "
                    "several numbers of agents (deterministic actions, unseen seeds).")
    parser.add_argument("controller",
                        help="'heuristic', 'random', 'orca' (privileged: reads the true "
                             "state), 'orca-sensor' (sensor-only), or a run folder / model "
                             "zip of mapf-train")
    parser.add_argument("--agents", type=int, nargs="+", default=list(AGENT_COUNTS),
                        help="numbers of agents")
    parser.add_argument("--episodes", type=int, default=128, help="episodes per N")
    parser.add_argument("--seed", type=int, default=EVAL_SEED,
                        help="base evaluation seed (keep the default: disjoint from training)")
    parser.add_argument("--h-mode", choices=H_MODES, default="real",
                        help="wm-mappo / wm-local ablations: h (and f) of the scene, zeros, "
                             "or another scene's")
    parser.add_argument("--batch-scenes", type=int, default=8,
                        help="episodes played in lockstep (speed only)")
    parser.add_argument("--videos", type=int, nargs="*", default=[],
                        help="episode indices to record as videos (for every N; into "
                             "--out/videos, so they need --out)")
    parser.add_argument("--env-option", action="append", default=[], metavar="KEY=VALUE",
                        help="mapf_env option, e.g. max_cycles=200 (repeatable)")
    parser.add_argument("--encoder", default=None,
                        help="encoder file instead of the one stored with a wm-mappo or "
                             "wm-local run")
    parser.add_argument("--filter", action="store_true",
                        help="also evaluate the controller behind the safety filter "
                             "(mapf_env.safety_filter): rows '<name> + filter' beside the "
                             "raw controller's")
    parser.add_argument("--name", default=None, help="controller name in the results")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress lines on stderr (the table is printed either way)")
    parser.add_argument("--out", default=None,
                        help="output folder for the rows, summaries and videos (default: "
                             "none, only the table is printed)")
    return parser


def progress_printer(name: str, episodes: int) -> Callable[[int, int, float], None]:
    """`evaluate_sweep`'s ``progress`` for `name`: one ``mapf-eval: ...`` line on stderr each."""
    def show(n_agents: int, done: int, seconds: float) -> None:
        line = (f"{name} N={n_agents} done ({done} episodes, {seconds:.1f} s)" if done == episodes
                else f"{name} N={n_agents}: {done}/{episodes} episodes, {seconds:.1f} s")
        print(f"mapf-eval: {line}", file=sys.stderr, flush=True)

    return show


@command("mapf-eval", extras=(WORLD_MODEL, RL), optional=(DISTRIBUTED,))
def eval_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mapf-eval``; returns the exit status."""
    args = eval_parser().parse_args(argv)
    if args.videos and args.out is None:
        raise ValueError("--videos needs --out (the videos are written to --out/videos)")
    print(evaluate_to_folder(args))
    return 0


def evaluate_to_folder(args: argparse.Namespace) -> str:
    """Run the sweep of `args` and write its files (none if ``args.out`` is None); the table.

    The output folder is checked and locked first, so an unusable or busy ``--out`` is an
    error before the controller is loaded or any episode runs, not after the sweep.
    """
    from mapf_common.provenance import provenance
    from mapf_experiment.controllers import controller_from_spec, observation_options
    from mapf_experiment.eval_origin import evaluation_options, origin_columns, origin_record
    from mapf_experiment.report import markdown_table, write_csv, write_json, write_text
    from mapf_experiment.stats import summarize
    from mapf_experiment.sweep import evaluate_sweep

    options = parse_env_options(args.env_option)
    where = contextlib.nullcontext() if args.out is None else folder_lock(args.out)
    with where as out:
        controllers = [controller_from_spec(args.controller, h_mode=args.h_mode,
                                            name=args.name, env_options=options,
                                            encoder_path=args.encoder)]
        options = evaluation_options(controllers[0], options, args.controller)  # its family
        if args.filter:
            from mapf_experiment.reference_controllers import FilteredBatchController

            controllers.append(FilteredBatchController(controllers[0]))
        record = provenance()
        origin = origin_columns(options, record)
        rows = [row for controller in controllers for row in evaluate_sweep(
            controller, args.agents, args.episodes, seed=args.seed,
            env_options={**options, **observation_options(controller)},
            batch_scenes=args.batch_scenes,
            video_dir=out / "videos" if args.videos else None, video_episodes=args.videos,
            extra=origin,
            progress=None if args.quiet else progress_printer(controller.name, args.episodes))]
        summary = [{**row, **origin} for row in summarize(rows)]
        table = markdown_table(summary)
        if out is None:
            return table
        write_json(out / "provenance.json",
                   origin_record(controllers[0], args.controller, options, record))
        write_csv(out / "rows.csv", rows)
        write_json(out / "rows.json", rows)
        write_csv(out / "summary.csv", summary)
        write_json(out / "summary.json", summary)
        write_text(out / "summary.md", table + "\n")
    return table


def experiment_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mapf-experiment``."""
    parser = argparse.ArgumentParser(
        prog="mapf-experiment", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="The thesis experiment end to end (world model, IPPO/MAPPO/WM-MAPPO, "
                    "generalization sweep, ablations, figures); re-running skips finished "
                    "stages.")
    parser.add_argument("--budget", choices=list(BUDGETS), default="smoke",
                        help="smoke: minutes (CI); cpu: about an hour here; full: thesis scale")
    parser.add_argument("--out", required=True, help="experiment folder")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bars in the tasks' logs")
    parser.add_argument("--executor", choices=("serial", "ray"), default="serial",
                        help="serial: every task here, one after another; ray: each training "
                             "and evaluation unit a Ray task (needs the distributed extra)")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="with --executor ray: an existing cluster (host:port, "
                             "ray://host:port or auto); default: a local Ray on this "
                             "machine's cores")
    parser.add_argument("--cpus-per-task", type=int, default=None,
                        help="CPUs (and torch threads) of each task; default 1 with either "
                             "executor (results depend on it: torch rounds differently on "
                             "another thread count)")
    parser.add_argument("--gpus-per-task", type=float, default=None,
                        help="with --executor ray: GPUs of each task (default 0)")
    parser.add_argument("--retries", type=int, default=None,
                        help="with --executor ray: attempts after the first of a task whose "
                             "worker died or that raised (default 2); tasks resume from "
                             "their checkpoints")
    return parser


def make_executor(args: argparse.Namespace) -> Executor:
    """The executor of `args` (``--executor`` and its options), connected.

    ValueError naming the option for an option of the ray executor without
    ``--executor ray``, bad numbers or an unreachable ``--ray-address``; ModuleNotFoundError
    for "ray" when it is not installed.
    """
    if args.executor == "serial":
        for option in ("ray_address", "gpus_per_task", "retries"):
            if getattr(args, option) is not None:
                raise ValueError(f"--{option.replace('_', '-')} needs --executor ray")
        return SerialExecutor(1 if args.cpus_per_task is None else args.cpus_per_task)
    require_modules("ray")
    defaults = {"cpus_per_task": 1, "gpus_per_task": 0, "retries": 2}
    options = {name: default if getattr(args, name) is None else getattr(args, name)
               for name, default in defaults.items()}
    executor = RayExecutor(args.ray_address, **options)
    executor.connect()
    return executor


EXPERIMENT_MODULES = ("torch", "tqdm", "tensorboard", "matplotlib", "stable_baselines3",
                      "supersuit")
"""What the pipeline's stages import; checked before the first stage starts."""


@command("mapf-experiment", extras=(WORLD_MODEL, RL), optional=(DISTRIBUTED,))
def experiment_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mapf-experiment``; returns the exit status."""
    args = experiment_parser().parse_args(argv)
    require_modules(*EXPERIMENT_MODULES)  # not after an hour of stages
    from mapf_experiment.pipeline import run_experiment

    executor = make_executor(args)
    results = run_experiment(args.budget, args.out, progress=not args.no_progress,
                             executor=executor)
    print(f"results written to {results}")
    return 0


if __name__ == "__main__":
    sys.exit(experiment_main())
