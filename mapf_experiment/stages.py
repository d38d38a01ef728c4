"""The experiment's stage runners: collect maps, train an autoencoder, train a policy, evaluate.

Each runner is one task of `mapf_experiment.plan` (picklable arguments, so that a Ray worker
can run it) and skips what it finds finished: the collection and the trainers resume on their
own, an encoder file or a rows file is never redone, a finished model.zip is not touched. The
training loops are imported inside the runners: planning an experiment (or importing this
module) loads neither torch nor SB3.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mapf_experiment.budgets import Budget
from mapf_experiment.labels import ControllerId, slug
from mapf_experiment.report import write_json
from sb3_ext.config import default_n_envs

WM_VARIANTS = {"skip": True, "noskip": False}
"""Autoencoder (encoder) variant → whether it has skip connections."""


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


def run_name(controller: ControllerId, n_agents: int | tuple[int, ...], seed: int) -> str:
    """A run folder's name: "ippo_n40_seed0", "ippo_mix10-20-40_seed0", "ippo_n40_seed0_thesis".

    The stem is the label of the algorithm and encoder (`controller`'s crowd and preset are
    named by the count part and the suffix).
    """
    stem = slug(ControllerId(controller.algo, encoder=controller.encoder).label)
    crowd = (f"mix{'-'.join(map(str, n_agents))}" if isinstance(n_agents, tuple)
             else f"n{n_agents}")
    return f"{stem}_{crowd}_seed{seed}" + (f"_{controller.preset}" if controller.preset else "")


def train_policy(budget: Budget, run_dir: Path, controller: ControllerId,
                 n_agents: int | tuple[int, ...], seed: int, steps: int,
                 encoders: dict[str, Path], progress: bool) -> Path:
    """Train (or finish) one PPO run with `sb3_ext.training` into `run_dir`; the run folder.

    `controller` names the algorithm, the encoder it reads (`encoders` by variant) and the
    preset (`sb3_ext.presets`; "": the budget's); `n_agents` is one robot count or a mixed
    crowd (a tuple). The run has `scenes_for` scenes. A run whose model.zip already has
    `steps` is not touched; an unfinished one (the experiment or its worker was killed) trains
    again from its start (`sb3_ext.training.restart_run`), so that the results do not depend
    on where it was interrupted.
    """
    from sb3_ext.config import preset_config
    from sb3_ext.runs import MODEL_FILE, model_timesteps
    from sb3_ext.training import restart_run, train

    model = run_dir / MODEL_FILE
    if model.exists() and model_timesteps(model) >= steps:
        return run_dir
    encoder = encoders[controller.encoder]
    config = preset_config(
        controller.preset or budget.preset, algo=controller.algo, n_agents=n_agents,
        total_steps=steps, seed=seed,
        encoder_path=str(encoder.resolve()) if controller.needs_encoder else None,
        n_envs=scenes_for(budget, n_agents), env_options=dict(budget.env_options),
        checkpoint_every=max(steps // 4, 1))
    if run_dir.is_dir():  # interrupted: again from the start, as if never interrupted
        restart_run(run_dir)
    train(config, run_dir, progress_bar=progress)
    return run_dir


def evaluate_cached(path: Path, spec: str | Path, controller: ControllerId, seed: int | None,
                    budget: Budget, agent_counts: tuple[int, ...],
                    videos: Path | None = None, episodes: int | None = None,
                    encoder: Path | None = None) -> list[dict[str, Any]]:
    """The sweep rows of one controller, cached at `path`.

    They are read from `path` if a previous run wrote them, else evaluated
    (`mapf_experiment.sweep.evaluate_sweep`, `episodes` per N, the budget's eval_episodes by
    default) and written there, labelled with `controller`'s label, its h_mode and the
    training `seed`. A world-model run loads `encoder` (this experiment's own encoder file;
    None: the path its config.json recorded), so that an experiment folder copied elsewhere
    (`mapf_experiment.snapshot`) still evaluates. A filtered `controller` runs behind the
    safety filter.
    """
    if path.exists():
        return json.loads(path.read_text(encoding="utf-8"))
    from mapf_experiment.controllers import controller_from_spec, observation_options
    from mapf_experiment.sweep import evaluate_sweep

    built = controller_from_spec(str(spec), h_mode=controller.h_mode, name=controller.label,
                                 env_options=budget.env_options, encoder_path=encoder,
                                 filtered=controller.filtered)
    rows = evaluate_sweep(built, agent_counts, episodes or budget.eval_episodes,
                          env_options={**budget.env_options, **observation_options(built)},
                          video_dir=videos, video_episodes=(0,) if videos else (),
                          extra={"train_seed": seed, "h_mode": controller.h_mode})
    write_json(path, rows)
    return rows
