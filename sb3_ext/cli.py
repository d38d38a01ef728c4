"""``mapf-train``: train IPPO, MAPPO or WM-MAPPO from the command line (`sb3_ext.training`).

    mapf-train --algo wm-mappo --agents 20 --steps 2000000 --encoder encoder.pt --out runs/wm
    mapf-train --algo mappo --agents 10 20 40 --n-envs 6 --out runs/mix   # a mixed crowd
    mapf-train --algo ippo --agents 20 --env-option scenario=rooms --out runs/rooms  # a family

``--preset`` picks the recipe (`sb3_ext.presets`: "thesis", every default of
`sb3_ext.config.PPOConfig` and the env, "recommended", "avoidance" or "avoidance-imitation");
options given on the command line
override the preset's values, and each ``--env-option KEY=VALUE`` (repeatable, parsed as
``mapf-eval`` parses it: `mapf_common.command_line.parse_env_options`) overrides the preset's
env option of that name. Running
the same command again continues the run in ``--out`` up to ``--steps``. Bad options exit with
status 2 and the config's message, before any training; so does an unusable ``--out`` (a
file, a device, a read-only location) and one another writer holds (`mapf_common.folder_lock`).
Every error is one ``mapf-train: error: ...`` line (`mapf_common.command_line`), a missing torch
or SB3 included. This module imports neither, so ``--help`` works without them.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from mapf_common.command_line import Extra, command, parse_env_options
from mapf_common.files import check_writable_target
from sb3_ext.algos import ALGOS, uses_world_model
from sb3_ext.config import (
    ADVANTAGE_NORMALIZATIONS,
    AGENTS_PER_STEP,
    ENCODER_PRECISIONS,
    IMITATION_TEACHERS,
    PPOConfig,
    default_n_envs,
    preset_config,
)
from sb3_ext.presets import PRESETS
from wm_encoder.cli import WORLD_MODEL

RL = Extra("rl", ("stable_baselines3", "supersuit", "rich", "tqdm"))
"""The ``rl`` extra (pyproject.toml): Stable-Baselines3, SuperSuit and SB3's progress bar."""

_DEFAULTS = PPOConfig()
_FROM_PRESET = "(default: the preset's; thesis: %s)"
_RECIPE_OPTIONS = {"lr": "learning_rate", "normalize_values": "normalize_values",
                   "value_norm": "value_norm",
                   "advantage_normalization": "advantage_normalization",
                   "imitate": "imitation_teacher", "imitation_steps": "imitation_steps",
                   "imitation_rounds": "imitation_rounds", "f_projection": "f_projection",
                   "h_projection": "h_projection"}
"""Options whose default is the preset's (argparse.SUPPRESS: absent unless given)."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mapf-train``."""
    parser = argparse.ArgumentParser(prog="mapf-train", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--algo", choices=ALGOS, default=_DEFAULTS.algo)
    parser.add_argument("--preset", choices=list(PRESETS), default=_DEFAULTS.preset,
                        help="training recipe (sb3_ext.presets): thesis values, the "
                             "recommended deviations that learn at large N, avoidance "
                             "(a contact ends the robot's attempt), or avoidance-imitation "
                             "(avoidance, starting from an imitation of the sensor-only "
                             "ORCA: robots that avoid each other)")
    parser.add_argument("--agents", type=int, nargs="+", default=_DEFAULTS.n_agents,
                        metavar="N",
                        help="robots per scene (thesis §5.3: 20); several distinct counts "
                             "train a mixed crowd, scene k getting the (k mod count)-th, so "
                             "--n-envs, when given, must be at least their number")
    parser.add_argument("--steps", type=int, default=_DEFAULTS.total_steps,
                        help="agent-steps to train for")
    parser.add_argument("--encoder", default=None,
                        help="frozen-encoder file (wm_encoder export); required for wm-mappo "
                             "and wm-local")
    parser.add_argument("--encoder-precision", choices=ENCODER_PRECISIONS, default=None,
                        help="frozen-encoder inference precision (wm-mappo and wm-local; "
                             f"default {_DEFAULTS.encoder_precision}: bfloat16 where native)")
    parser.add_argument("--seed", type=int, default=_DEFAULTS.seed)
    parser.add_argument("--env-option", action="append", default=[], metavar="KEY=VALUE",
                        help="mapf_env option, e.g. scenario=rooms or max_cycles=200 "
                             "(repeatable; over the preset's env options)")
    parser.add_argument("--out", required=True, help="run folder (resumed if it holds a run)")
    parser.add_argument("--n-envs", type=int, default=None,
                        help="scenes stepped together (default %(default)s: by the rule of "
                             "sb3_ext.config.default_n_envs, about "
                             f"{AGENTS_PER_STEP} robots per step whatever --agents: "
                             f"{default_n_envs(20)} scenes at 20 robots, "
                             f"{default_n_envs(100)} at 100, whole rounds of a mixed crowd's "
                             "counts; so an update sees the same number of agent-steps at "
                             "every N. A value given here wins)")
    parser.add_argument("--num-cpus", type=int, default=_DEFAULTS.num_cpus,
                        help="worker processes for the scenes (0: none)")
    parser.add_argument("--lr", type=float, default=argparse.SUPPRESS,
                        help="Adam learning rate " + _FROM_PRESET % _DEFAULTS.learning_rate)
    parser.add_argument("--checkpoint-every", type=int, default=_DEFAULTS.checkpoint_every,
                        help="agent-steps between checkpoints (0: none)")
    parser.add_argument("--normalize-values", action="store_true", default=argparse.SUPPRESS,
                        help="VecNormalize(norm_reward=True), a stand-in for MAPPO's ValueNorm "
                             "(default: the preset's)")
    parser.add_argument("--value-norm", action="store_true", default=argparse.SUPPRESS,
                        help="MAPPO's ValueNorm: the critic learns normalized returns "
                             "(excludes --normalize-values; default: the preset's)")
    parser.add_argument("--advantage-normalization", choices=ADVANTAGE_NORMALIZATIONS,
                        default=argparse.SUPPRESS,
                        help="standardize advantages per minibatch (SB3), over the whole "
                             "rollout (batch, MAPPO), per agent, or not at all "
                             + _FROM_PRESET % _DEFAULTS.advantage_normalization)
    parser.add_argument("--imitate", choices=IMITATION_TEACHERS, default=argparse.SUPPRESS,
                        help="start PPO from a policy imitating this controller, learned by "
                             "DAgger on the training env (sb3_ext.imitation; default: the "
                             "preset's; thesis: none)")
    parser.add_argument("--imitation-steps", type=int, default=argparse.SUPPRESS,
                        help="agent-steps of demonstrations per warm-start round, not counted "
                             "in --steps " + _FROM_PRESET % _DEFAULTS.imitation_steps)
    parser.add_argument("--imitation-rounds", type=int, default=argparse.SUPPRESS,
                        help="warm-start rounds: 1 is behaviour cloning, more add DAgger "
                             "rounds " + _FROM_PRESET % _DEFAULTS.imitation_rounds)
    parser.add_argument("--f-projection", type=int, default=argparse.SUPPRESS, metavar="K",
                        help="wm-local: f (the encoder's spatial channels at the robot) enters "
                             "the policy through a learned linear map to K values, trained "
                             "with it (default: the preset's; thesis: none, f as it is)")
    parser.add_argument("--h-projection", type=int, default=argparse.SUPPRESS, metavar="K",
                        help="wm-mappo and wm-local: h enters the policy through a learned "
                             "linear map to K values, trained with it (default: the preset's; "
                             "thesis: none, h as it is)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-resume", action="store_true",
                        help="fail instead of continuing a run already in --out")
    return parser


def build_config(args: argparse.Namespace) -> PPOConfig:
    """The `PPOConfig` of parsed ``mapf-train`` arguments: the preset, then what was given.

    ``--n-envs`` absent gives None, i.e. `sb3_ext.config.default_n_envs`'s scenes for
    ``--agents``. ``--env-option`` pairs are merged over the preset's env options.
    ValueError (from `parse_env_options` or `PPOConfig`) for a bad value, an unknown env
    option included.
    """
    env_options = parse_env_options(args.env_option)
    if "n_agents" in env_options:
        raise ValueError("--env-option n_agents=... is not an option of mapf-train: use --agents")
    recipe = {name: getattr(args, option) for option, name in _RECIPE_OPTIONS.items()
              if hasattr(args, option)}  # given on the command line: over the preset
    return preset_config(args.preset, algo=args.algo, n_agents=args.agents,
                         total_steps=args.steps, encoder_path=args.encoder,
                         encoder_precision=args.encoder_precision
                         or _DEFAULTS.encoder_precision, seed=args.seed,
                         n_envs=args.n_envs, num_cpus=args.num_cpus,
                         checkpoint_every=args.checkpoint_every, env_options=env_options,
                         **recipe)


@command("mapf-train", extras=(WORLD_MODEL, RL))
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.out:
        parser.error("--out must name a run folder, got '' (which would be the current folder)")
    given = [option for option, value in (("--encoder", args.encoder),
                                          ("--encoder-precision", args.encoder_precision))
             if value is not None]
    if given and not uses_world_model(args.algo):
        parser.error(f"{' and '.join(given)} appl{'ies' if len(given) == 1 else 'y'} to "
                     f"wm-mappo and wm-local only, not to --algo {args.algo} (which uses no "
                     "encoder)")
    try:
        config = build_config(args)
    except ValueError as error:
        parser.error(str(error))
    check_writable_target(args.out, kind="folder")  # before the seconds SB3 takes to import
    from sb3_ext.training import train  # SB3 and torch load only once the options are valid

    path = train(config, args.out, progress_bar=not args.no_progress,
                 resume=not args.no_resume, verbose=1 if args.no_progress else 0)
    print(f"model saved to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
