"""Which objective teaches robots to avoid each other: candidate recipes trained side by side.

    python benchmarks/bench_avoidance.py [--agents 20] [--steps 1500000] [--episodes 64]
                                         [--seeds 0] [--candidates recommended ...] [--out DIR]

Each candidate is the ``recommended`` preset (`sb3_ext.presets`) with some of the objective
and observation options of `mapf_env.config.NavigationConfig` changed (own velocity, a
history of LIDAR scans, near-miss shaping, the contact penalty, a contact that ends the
robot's attempt), trained with IPPO from
scratch at ``--agents`` robots on ``open`` (scenes by `sb3_ext.config.default_n_envs`), then
played on ``--episodes`` held-out episodes (`mapf_experiment.sweep`, deterministic actions,
the observation options the run was trained with). Printed per candidate and training seed:
collision-free agent success (the primary metric: arrived without ever touching), agent
success, safe rate (robots that never touched), contact steps per robot, and the training
seconds; first the same columns for the references that need no training, the heuristic and
the sensor-only ORCA (`mapf_env.orca`), on the same episodes. The runs stay in ``--out``
(default: a temporary folder).
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from bench_large_n import StartFrom  # the script's folder is on sys.path

from mapf_experiment.batch_controller import Controller
from mapf_experiment.controllers import controller_from_spec, observation_options
from mapf_experiment.intervals import clip_interval, mean_interval
from mapf_experiment.sweep import evaluate_sweep
from sb3_ext.config import preset_config
from sb3_ext.runs import MODEL_FILE, checkpoint_path
from sb3_ext.training import train

SENSING = {"observe_velocity": True, "lidar_history": 3}
"""What Long et al. 2018 give their policy beyond one scan: its velocity, the last 3 scans."""

CANDIDATES: dict[str, dict[str, Any]] = {
    "recommended": {},
    "velocity": {"observe_velocity": True},
    "velocity + 3 scans": SENSING,
    "3 scans + near-miss 0.05": {**SENSING, "near_miss_penalty": 0.05,
                                 "near_miss_distance": 0.06},
    "3 scans + near-miss 0.2 + collision -1": {**SENSING, "near_miss_penalty": 0.2,
                                               "near_miss_distance": 0.06,
                                               "collision_reward": -1.0},
    "3 scans + near-miss 0.5 + collision -5": {**SENSING, "near_miss_penalty": 0.5,
                                               "near_miss_distance": 0.06,
                                               "collision_reward": -5.0},
    "3 scans + hard contacts": {**SENSING, "on_collision": "stop"},
    "respawn": {"contact_response": "respawn"},
    "3 scans + respawn": {**SENSING, "contact_response": "respawn"},
    "recommended, then respawn": {"contact_response": "respawn"},
    "3 scans + respawn, Long et al.'s weights": {
        **SENSING, "contact_response": "respawn", "contact_end_reward": -15.0,
        "goal_reward": 15.0, "progress_weight": 2.5, "collision_reward": 0.0},
}
"""Each candidate's env options over the ``recommended`` preset's."""

LONG_IN_RADII = {"contact_response": "respawn", "contact_end_reward": -15.0,
                 "goal_reward": 15.0, "progress_weight": 15.0, "collision_reward": 0.0}
"""Long et al.'s weights in robot radii: their 2.5 per metre with 0.12 m robots is 0.3 per
radius, ours 1 per world unit with 0.02 robots is 0.02 per radius; progress_weight 15 gives
back their balance of progress against the +-15 (their robots and ours both top out at about
8-10 radii per second)."""

CANDIDATES.update({
    "respawn, Long et al.'s weights in radii": LONG_IN_RADII,
    "respawn, Long et al.'s weights in radii, gamma 0.99": LONG_IN_RADII,
    "3 scans + respawn, Long et al.'s weights in radii, gamma 0.99": {**SENSING,
                                                                      **LONG_IN_RADII},
})

UNIT = {"observation_units": "unit"}
"""Every observation value divided by its natural scale (the LIDAR by its range)."""

CANDIDATES.update({
    "unit observations": UNIT,
    "unit observations + respawn in radii": {**UNIT, **LONG_IN_RADII},
    "unit observations + 3 scans + respawn in radii": {**UNIT, **SENSING, **LONG_IN_RADII},
})

NEAR_MISS_IN_RADII = {"near_miss_penalty": 0.3, "near_miss_distance": 0.06}
"""A near miss (a gap under two radii) costs about one step of full progress at weight 15."""

CANDIDATES.update({
    "unit observations + respawn in radii + near-miss": {**UNIT, **LONG_IN_RADII,
                                                         **NEAR_MISS_IN_RADII},
    "unit observations + 3 scans + respawn in radii + near-miss": {
        **UNIT, **SENSING, **LONG_IN_RADII, **NEAR_MISS_IN_RADII},
})

CANDIDATES.update({
    "unit observations + respawn in radii + near-miss, contact -30": {
        **UNIT, **LONG_IN_RADII, **NEAR_MISS_IN_RADII, "contact_end_reward": -30.0},
})

PPO_OVERRIDES: dict[str, dict[str, Any]] = {
    "respawn, Long et al.'s weights in radii, gamma 0.99": {"gamma": 0.99, "gae_lambda": 0.95},
    "3 scans + respawn, Long et al.'s weights in radii, gamma 0.99": {"gamma": 0.99,
                                                                      "gae_lambda": 0.95},
    "avoidance preset, entropy 0.01": {"ent_coef": 0.01},
}
"""Candidates that change `PPOConfig` fields besides the env options (Long et al.: 0.99, 0.95)."""

CANDIDATES["avoidance preset"] = {}
CANDIDATES["avoidance preset + geodesic progress"] = {"progress_metric": "geodesic"}

CANDIDATES["avoidance preset, entropy 0.01"] = {}

PRESET_OF = {"avoidance preset": "avoidance", "avoidance preset + geodesic progress": "avoidance",
             "avoidance preset, entropy 0.01": "avoidance"}
"""Candidates trained from another preset than ``recommended`` (`sb3_ext.presets`)."""

IMITATION_SENSING = {"observe_velocity": True, "lidar_history": 2}
"""What the sensor-only ORCA reads beyond one scan: the previous scan and (estimated from the
goal vector's change) its own velocity; the imitating policy is given the same."""

CANDIDATES["avoidance preset + velocity + 2 scans"] = IMITATION_SENSING
PRESET_OF["avoidance preset + velocity + 2 scans"] = "avoidance"
CANDIDATES["imitation of the sensor-only ORCA (avoidance-imitation preset)"] = {}
PRESET_OF["imitation of the sensor-only ORCA (avoidance-imitation preset)"] = (
    "avoidance-imitation")
CANDIDATES["imitation of the sensor-only ORCA, one scan, no velocity"] = {
    "observe_velocity": False, "lidar_history": 1}
PRESET_OF["imitation of the sensor-only ORCA, one scan, no velocity"] = "avoidance-imitation"
CANDIDATES["imitation of the heuristic"] = {}
PRESET_OF["imitation of the heuristic"] = "avoidance-imitation"
PPO_OVERRIDES["imitation of the heuristic"] = {"imitation_teacher": "heuristic"}
CANDIDATES["behaviour cloning of the sensor-only ORCA (1 round, as many samples)"] = {}
PRESET_OF["behaviour cloning of the sensor-only ORCA (1 round, as many samples)"] = (
    "avoidance-imitation")
PPO_OVERRIDES["behaviour cloning of the sensor-only ORCA (1 round, as many samples)"] = {
    "imitation_rounds": 1, "imitation_steps": 480_000}

CANDIDATES["imitation of the sensor-only ORCA + geodesic progress"] = {
    "progress_metric": "geodesic"}
CANDIDATES["imitation of the sensor-only ORCA + geodesic progress + position"] = {
    "progress_metric": "geodesic", "observe_position": True}
PRESET_OF.update({name: "avoidance-imitation" for name in (
    "imitation of the sensor-only ORCA + geodesic progress",
    "imitation of the sensor-only ORCA + geodesic progress + position")})
"""For the obstacle families: the reward along the free-space path, and (beyond what the
targets allow a policy to observe) the robot's own position, without which nothing tells it
where a door is."""

WARM_START_ONLY = {
    "sensor-only ORCA imitated, before PPO":
        "imitation of the sensor-only ORCA (avoidance-imitation preset)",
    "heuristic imitated, before PPO": "imitation of the heuristic",
    "sensor-only ORCA cloned (1 round), before PPO":
        "behaviour cloning of the sensor-only ORCA (1 round, as many samples)",
}
"""Rows that play a candidate's warm-started policy (its run's step-0 checkpoint, saved by
`sb3_ext.training` before PPO's first update) instead of the trained one: what the imitation
alone gives, and so what PPO added."""
CANDIDATES.update({name: CANDIDATES[base] for name, base in WARM_START_ONLY.items()})

FINE_TUNED = {"recommended, then respawn": "recommended"}
"""Candidates that start from another candidate's trained policy (same N, steps and seed)."""

DEFAULT_STEPS = 1_500_000
"""Agent-steps each candidate trains by default."""

COLUMNS = ("cf. agent success", "agent success", "safe rate", "contact steps/robot")
REFERENCES = ("heuristic", "orca-sensor", "orca")


def held_out(controller: Controller, n_agents: int, episodes: int,
             scenario: str = "open") -> dict[str, float]:
    """The means of `COLUMNS` over `episodes` held-out episodes of `n_agents` robots."""
    rows = evaluate_sweep(controller, (n_agents,), episodes,
                          env_options={"scenario": scenario, **observation_options(controller)})
    keys = ("agent_success_collision_free", "agent_success", "safe_rate",
            "collisions_per_agent")
    return {column: float(np.mean([row[key] for row in rows]))
            for column, key in zip(COLUMNS, keys, strict=True)}


def run_folder(root: Path, name: str, n_agents: int, seed: int,
               steps: int = DEFAULT_STEPS, scenario: str = "open") -> Path:
    """Where candidate `name` is trained (steps and family named unless the defaults)."""
    slug = name.replace(" ", "").replace("+", "_").replace(",", "").replace("'", "")
    budget = "" if steps == DEFAULT_STEPS else f"_{steps}steps"
    family = "" if scenario == "open" else f"_{scenario}"
    return root / f"{slug}_n{n_agents}_seed{seed}{budget}{family}"


def train_candidate(root: Path, name: str, n_agents: int, steps: int, seed: int,
                    scenario: str = "open") -> float:
    """Train candidate `name` (kept if already there); the seconds it took.

    A `FINE_TUNED` candidate first trains the one it starts from, then `steps` more from its
    policy (a curriculum on the objective: learn to arrive, then that a contact ends it).
    """
    callbacks = None
    if name in FINE_TUNED:
        base = FINE_TUNED[name]
        train_candidate(root, base, n_agents, steps, seed, scenario)
        callbacks = [StartFrom(run_folder(root, base, n_agents, seed, steps, scenario)
                               / MODEL_FILE)]
    config = preset_config(PRESET_OF.get(name, "recommended"), algo="ippo", n_agents=n_agents,
                           total_steps=steps, checkpoint_every=0, seed=seed,
                           env_options={**({} if scenario == "open" else {"scenario": scenario}),
                                        **CANDIDATES[name]},
                           **PPO_OVERRIDES.get(name, {}))
    run = run_folder(root, name, n_agents, seed, steps, scenario)
    start = time.perf_counter()
    if not (run / MODEL_FILE).exists():
        train(config, run, progress_bar=False, callbacks=callbacks)
    return time.perf_counter() - start


def _line(name: str, values: dict[str, float], extra: str = "") -> str:
    cells = " | ".join(f"{values[column]:.3f}" for column in COLUMNS)
    return f"{name} | {cells} | {extra}"


def _across_seeds(name: str, rows: list[dict[str, float]]) -> str:
    """One line: each column's mean over seeds, its 95 % t interval clipped to its range."""
    cells = []
    for column in COLUMNS:
        interval = mean_interval([row[column] for row in rows])
        bounds = (0.0, math.inf) if column == "contact steps/robot" else (0.0, 1.0)
        low, high = clip_interval(interval.low, interval.high, bounds)
        cells.append(f"{interval.mean:.3f} [{low:.3f}, {high:.3f}]")
    return f"{name} | " + " | ".join(cells) + " | "


def main() -> None:
    """Play the references, train and play every candidate asked for; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=20)
    parser.add_argument("--eval-agents", type=int, nargs="+", default=None,
                        help="robot counts of the held-out episodes (default: --agents)")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--scenario", default="open",
                        help="scenario family of training and held-out episodes")
    parser.add_argument("--candidates", nargs="+", default=list(CANDIDATES),
                        choices=list(CANDIDATES), metavar="NAME")
    parser.add_argument("--out", default=None, help="folder for the runs (default: a temp one)")
    parser.add_argument("--skip-references", action="store_true",
                        help="do not play the references (printed by an earlier call)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (1, as the experiment's executors give each task)")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    counts = args.eval_agents or [args.agents]
    print(f"IPPO from scratch at N={args.agents} on {args.scenario}, {args.steps:,} agent-steps; "
          f"held-out: {args.episodes} episodes at N = {', '.join(map(str, counts))}")
    print("controller | N | " + " | ".join(COLUMNS) + " | training seconds")
    for spec in () if args.skip_references else REFERENCES:
        for n in counts:
            values = held_out(controller_from_spec(spec), n, args.episodes, args.scenario)
            print(_line(f"{spec} | {n}", values), flush=True)
    with tempfile.TemporaryDirectory() as temporary:
        root = Path(args.out or temporary)
        for name in args.candidates:
            per_seed: dict[int, list[dict[str, float]]] = {n: [] for n in counts}
            for seed in args.seeds:
                trained = WARM_START_ONLY.get(name, name)
                seconds = train_candidate(root, trained, args.agents, args.steps, seed,
                                          args.scenario)
                run = run_folder(root, trained, args.agents, seed, args.steps, args.scenario)
                if name in WARM_START_ONLY:
                    run = checkpoint_path(run, 0)
                for n in counts:
                    values = held_out(controller_from_spec(str(run), name=name), n,
                                      args.episodes, args.scenario)
                    per_seed[n].append(values)
                    print(_line(f"{name} (seed {seed}) | {n}", values, f"{seconds:.0f}"),
                          flush=True)
            if len(args.seeds) > 1:
                for n in counts:
                    print(_across_seeds(f"{name} ({len(args.seeds)} seeds) | {n}", per_seed[n]),
                          flush=True)


if __name__ == "__main__":
    main()
