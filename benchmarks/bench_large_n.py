"""Which training recipe learns at large N: candidate fixes trained from scratch, side by side.

    python benchmarks/bench_large_n.py [--agents 40] [--steps 1000000] [--episodes 32]
                                       [--candidates thesis collision-0.1 ...] [--out DIR]

Each candidate is the thesis preset (`sb3_ext.presets`) with one change (a reward weight, a
normalization, an entropy bonus, a curriculum start), trained with IPPO from scratch at
``--agents`` robots (scenes chosen so that each update sees about 160 robots, as in the
experiment), seed 0, then evaluated on ``--episodes`` held-out episodes
(`mapf_experiment.sweep`, deterministic actions). It prints, per candidate: agent success of
the training episodes at 40%, 70% and 100% of the steps (from the run's diagnostics.csv),
the held-out agent success and steps in contact per robot, the seconds it took, and the
first agent-step at which the training episodes' agent success reached 0.9. The runs stay in
``--out`` (default: a temporary folder), so ``mapf_experiment.training_curves`` can plot them.

``curriculum`` starts from the policy of the ``thesis`` candidate trained at N = 20 for the
same number of steps (trained first if needed), i.e. "continue an N=20 run at N".
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from mapf_experiment.controllers import controller_from_spec
from mapf_experiment.sweep import evaluate_sweep
from sb3_ext.config import preset_config
from sb3_ext.diagnostics_file import DIAGNOSTICS_FILE, read_diagnostics
from sb3_ext.model_files import read_policy_state
from sb3_ext.runs import MODEL_FILE
from sb3_ext.training import train

CANDIDATES: dict[str, dict[str, Any]] = {
    "thesis": {},
    "collision-0.3": {"env_options": {"collision_reward": -0.3}},
    "collision-0.1 (recommended)": {"env_options": {"collision_reward": -0.1}},
    "collision-0": {"env_options": {"collision_reward": 0.0}},
    "progress-x50": {"env_options": {"progress_weight": 50.0}},
    "vecnormalize": {"normalize_values": True},
    "value-norm": {"value_norm": True},
    "agent-advantages": {"advantage_normalization": "agent"},
    "entropy-0.01": {"ent_coef": 0.01},
    "shared-progress": {"env_options": {"shared_progress": True}},
    "curriculum": {},
}
"""Each candidate's PPOConfig changes to the thesis preset."""


class StartFrom(BaseCallback):
    """Load another run's policy weights when training starts (a curriculum step)."""

    def __init__(self, model_zip: Path) -> None:
        super().__init__()
        self.model_zip = model_zip

    def _on_training_start(self) -> None:
        self.model.policy.load_state_dict(read_policy_state(self.model_zip))

    def _on_step(self) -> bool:
        return True


def _train(out: Path, n_agents: int, steps: int, changes: dict[str, Any],
           callbacks: list[BaseCallback] | None = None) -> tuple[Path, float]:
    config = preset_config("thesis", algo="ippo", n_agents=n_agents, total_steps=steps,
                           n_envs=max(1, round(160 / n_agents)), checkpoint_every=0, seed=0,
                           **changes)
    start = time.perf_counter()
    if not (out / MODEL_FILE).exists():
        train(config, out, progress_bar=False, callbacks=callbacks)
    return out, time.perf_counter() - start


def _first_reaching(rows: list[dict[str, float]], level: float) -> float:
    for row in rows:
        if row.get("mapf/agent_success", 0.0) >= level:
            return row["timesteps"]
    return float("nan")


def _at(rows: list[dict[str, float]], fraction: float, steps: int) -> float:
    """Mean training-episode agent success of the rollouts within 5% of fraction·steps."""
    near = [r["mapf/agent_success"] for r in rows if "mapf/agent_success" in r
            and abs(r["timesteps"] - fraction * steps) <= 0.05 * steps]
    return float(np.mean(near)) if near else float("nan")


def run_candidate(name: str, root: Path, n_agents: int, steps: int, episodes: int,
                  log: Callable[[str], None] = print) -> dict[str, Any]:
    """Train and evaluate one candidate; its row of the printed table."""
    callbacks = None
    if name == "curriculum":
        base, _ = _train(root / f"thesis_n20_{steps}", 20, steps, {})
        callbacks = [StartFrom(base / MODEL_FILE)]
    run, seconds = _train(root / f"{name.split()[0]}_n{n_agents}", n_agents, steps,
                          CANDIDATES[name], callbacks)
    rows = read_diagnostics(run / DIAGNOSTICS_FILE)
    config_options = CANDIDATES[name].get("env_options", {})
    controller = controller_from_spec(str(run), name=name, env_options=config_options)
    held_out = evaluate_sweep(controller, (n_agents,), episodes, env_options=config_options)
    row = {"candidate": name, **{f"train@{f:.0%}": _at(rows, f, steps) for f in (0.4, 0.7, 1)},
           "held-out agent success": float(np.mean([r["agent_success"] for r in held_out])),
           "contact steps/robot": float(np.mean([r["collisions_per_agent"] for r in held_out])),
           "first 0.9 at": _first_reaching(rows, 0.9), "seconds": seconds}
    log(" | ".join(f"{v:.3g}" if isinstance(v, float) else str(v) for v in row.values()))
    return row


def main() -> None:
    """Train every candidate asked for and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=40)
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--candidates", nargs="+", default=list(CANDIDATES),
                        choices=list(CANDIDATES), metavar="NAME")
    parser.add_argument("--out", default=None, help="folder for the runs (default: a temp one)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as temporary:
        root = Path(args.out or temporary)
        print(f"IPPO from scratch at N={args.agents}, {args.steps:,} agent-steps, seed 0; "
              f"held-out: {args.episodes} episodes")
        print("candidate | train@40% | train@70% | train@100% | held-out agent success | "
              "contact steps/robot | first 0.9 at | seconds")
        for name in args.candidates:
            run_candidate(name, root, args.agents, args.steps, args.episodes)


if __name__ == "__main__":
    main()
