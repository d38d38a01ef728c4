"""The dependency direction: mapf_env must stay free of torch."""

from __future__ import annotations

import subprocess
import sys


def test_import_does_not_load_torch() -> None:
    code = ("import sys, mapf_env; env = mapf_env.parallel_env(n_agents=2); env.reset(seed=0);"
            " env.state(); print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"



def test_rollout_and_video_are_package_attributes() -> None:
    """``mapf_env.video`` and ``mapf_env.rollout`` work after ``import mapf_env`` alone.

    The video module (OpenCV) loads only when used.
    """
    code = ("import sys, mapf_env; before = 'mapf_env.video' in sys.modules; "
            "print(before, callable(mapf_env.video.write_video), "
            "callable(mapf_env.rollout.run_episode))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == ["False", "True", "True"]


def test_integrations_load_their_library_only_when_imported() -> None:
    """``import mapf_env`` and ``mapf_env.integrations`` load neither Ray, TorchRL nor torch.

    The routes into RLlib and TorchRL are their own modules, imported by name.
    """
    code = ("import sys, mapf_env, mapf_env.integrations; "
            "print(sorted(m for m in ('torch', 'ray', 'torchrl', 'tensordict', "
            "'mapf_env.integrations.rllib', 'mapf_env.integrations.torchrl') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"
