"""`TrainingDiagnostics`: what a PPO run learns, one row per rollout, in TensorBoard and a CSV.

Why a run stalls is rarely visible in the return alone. This callback keeps, per rollout (one
PPO iteration), everything needed to say what the robots and the optimizer are doing:

- **episodes**: ``mapf/<metric>`` for `mapf_env.metrics.METRICS` and `DIAGNOSTIC_METRICS`
  (agent success, collisions and contacts per agent, the return per agent split into its
  reward terms progress, collision, goal, team), averaged over the episodes that ended in
  the rollout. They come from the env's end-of-episode metrics through
  `sb3_ext.callbacks.MapfMetricsCallback`, which must run before this callback.
- **rollout**, from SB3's rollout buffer once GAE is computed: ``diag/advantage_std`` and
  ``diag/advantage_abs_mean`` (the scale PPO's gradient sees before its normalization),
  ``diag/return_mean`` and ``diag/return_std`` (the value targets), ``diag/value_mean``,
  ``diag/reward_mean`` and ``diag/reward_std`` (per agent-step), ``diag/action_norm`` (mean
  length of the clipped force, 0 … √2: do the robots move?), and ``diag/log_std`` (the
  policy's mean log-std over the rollout's observations, at most `LOG_STD_SAMPLE` of them:
  how much it still explores).
- **update**: what SB3's PPO logs while it trains on **that** rollout: ``train/entropy_loss``,
  ``train/value_loss``, ``train/explained_variance``, ``train/approx_kl``,
  ``train/clip_fraction``, ``train/policy_gradient_loss``, …

The ``mapf/`` and ``diag/`` values go to SB3's logger (so TensorBoard gets them at its next dump)
and every row, with ``timesteps`` (agent-steps at the end of the rollout), to
``diagnostics.csv`` in the run folder. SB3 logs an update's ``train/`` values only after it
dumped the rollout's, so a row is completed when the next rollout starts (or training ends):
each row pairs a rollout with the update trained on it.

The CSV is rewritten whole, atomically, after every row (a run has a few hundred rows, a few
kB each): a crash leaves the previous complete file. A resumed run keeps the rows up to the
step it resumes from and drops later ones (a crash after the last checkpoint trained steps
that the resume trains again). Columns are the union of the rows' keys; a value a row lacks
(e.g. no episode ended in that rollout) is empty.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_ext.diagnostics_file import DIAGNOSTICS_FILE, read_diagnostics, write_diagnostics

__all__ = ["DIAGNOSTICS_FILE", "LOG_STD_SAMPLE", "TrainingDiagnostics", "policy_log_std",
           "read_diagnostics", "rollout_statistics", "write_diagnostics"]

LOG_STD_SAMPLE = 4096
"""At most this many of a rollout's observations (evenly strided) give ``diag/log_std``."""

_LOGGED_PREFIXES = ("mapf/", "diag/")
_UPDATE_PREFIX = "train/"


def rollout_statistics(advantages: np.ndarray, returns: np.ndarray, values: np.ndarray,
                       rewards: np.ndarray, actions: np.ndarray) -> dict[str, float]:
    """The ``diag/`` statistics of one rollout buffer (arrays of any shape; actions (..., 2))."""
    forces = np.clip(actions, -1.0, 1.0).reshape(-1, actions.shape[-1])
    return {
        "diag/advantage_std": float(np.std(advantages)),
        "diag/advantage_abs_mean": float(np.mean(np.abs(advantages))),
        "diag/return_mean": float(np.mean(returns)),
        "diag/return_std": float(np.std(returns)),
        "diag/value_mean": float(np.mean(values)),
        "diag/reward_mean": float(np.mean(rewards)),
        "diag/reward_std": float(np.std(rewards)),
        "diag/action_norm": float(np.mean(np.linalg.norm(forces, axis=1))),
    }


def policy_log_std(policy: Any, observations: np.ndarray) -> float | None:
    """Mean log-std of `policy`'s action distribution over (a stride of) `observations`.

    None for a policy whose distribution is not Gaussian-based (no ``distribution.scale``).
    """
    flat = observations.reshape(-1, observations.shape[-1])
    flat = flat[::max(1, len(flat) // LOG_STD_SAMPLE)][:LOG_STD_SAMPLE]
    with th.no_grad():
        distribution = policy.get_distribution(th.as_tensor(flat, device=policy.device))
    scale = getattr(getattr(distribution, "distribution", None), "scale", None)
    return None if scale is None else float(th.log(scale).mean().cpu())


class TrainingDiagnostics(BaseCallback):
    """Record the rollout and update diagnostics of every PPO iteration (module docstring).

    Args:
        csv_path: the CSV to write (`DIAGNOSTICS_FILE` in the run folder); its folder must
            exist.
    """

    def __init__(self, csv_path: str | Path, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.csv_path = Path(csv_path)
        self.rows: list[dict[str, float]] = []
        self._pending: dict[str, float] | None = None

    def _on_training_start(self) -> None:
        self.rows = ([row for row in read_diagnostics(self.csv_path)
                      if row["timesteps"] <= self.num_timesteps]
                     if self.csv_path.exists() else [])
        self._pending = None

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buffer = self.model.rollout_buffer
        stats = rollout_statistics(buffer.advantages, buffer.returns, buffer.values,
                                   buffer.rewards, buffer.actions)
        log_std = policy_log_std(self.model.policy, buffer.observations)
        if log_std is not None:
            stats["diag/log_std"] = log_std
        for key, value in stats.items():
            self.logger.record(key, value)
        logged = {key: float(value) for key, value in self.logger.name_to_value.items()
                  if key.startswith(_LOGGED_PREFIXES)}
        self._pending = {"timesteps": float(self.num_timesteps), **logged}

    def _on_rollout_start(self) -> None:
        self._complete_row()

    def _on_training_end(self) -> None:
        self._complete_row()

    def _complete_row(self) -> None:
        """Add the update's ``train/`` values to the pending rollout row and write the CSV."""
        if self._pending is None:
            return
        update = {key: float(value) for key, value in self.logger.name_to_value.items()
                  if key.startswith(_UPDATE_PREFIX)}
        self.rows.append({**self._pending, **update})
        self._pending = None
        write_diagnostics(self.csv_path, self.rows)
