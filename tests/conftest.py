"""Skip the test folders whose optional extras are not installed.

``pip install -e ".[dev]"`` gives the environment only; the world-model tests need the
``world-model`` extra (torch) and the RL tests the ``rl`` extra as well. CI installs all.
"""

from __future__ import annotations

import importlib.util


def _missing(*modules: str) -> bool:
    return any(importlib.util.find_spec(module) is None for module in modules)


collect_ignore = []
if _missing("torch", "tqdm", "matplotlib", "tensorboard"):
    collect_ignore.append("wm_encoder")
if _missing("torch", "stable_baselines3", "supersuit"):
    collect_ignore.append("sb3_ext")
if _missing("torch", "stable_baselines3", "supersuit", "matplotlib"):
    collect_ignore.append("mapf_experiment")
