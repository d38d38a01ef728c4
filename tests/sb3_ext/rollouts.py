"""Test helpers for vec-env rollouts: random actions, a recorded rollout, SB3's own view."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback


def random_actions(steps: int, n_envs: int, seed: int = 0) -> np.ndarray:
    """(steps, n_envs, 2) float32 forces uniform in [-1, 1], as a policy's output would be."""
    return np.random.default_rng(seed).uniform(-1, 1, (steps, n_envs, 2)).astype(np.float32)


def rollout(venv, actions: np.ndarray) -> list[tuple]:
    """``[(reset observations,), step results...]`` of `actions` on `venv`, which is closed."""
    out = [(venv.reset(),)]
    out += [venv.step(a) for a in actions]
    venv.close()
    return out


class StepRecorder(BaseCallback):
    """Keeps, for each rollout step, SB3's own dones, infos and (raw) rewards.

    The rewards are copied before SB3 adds the bootstrap of a time-out, so a test can compare
    them with the rollout buffer's.
    """

    def __init__(self) -> None:
        super().__init__()
        self.steps: list[tuple[np.ndarray, list[dict], np.ndarray]] = []

    def _on_step(self) -> bool:
        self.steps.append((self.locals["dones"].copy(), self.locals["infos"],
                           self.locals["rewards"].copy()))
        return True
