"""The package faces of wm_encoder and sb3_ext, and what their light modules import."""

from __future__ import annotations

import subprocess
import sys
import warnings

import pytest


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout


def test_observation_layouts_import_without_sb3_or_torch() -> None:
    """The env-side wrapper needs neither SB3 nor torch (no import of the extractor)."""
    out = _run("import sys, sb3_ext.observations, sb3_ext.config, sb3_ext.representations; "
               "print('stable_baselines3' in sys.modules, 'torch' in sys.modules)")
    assert out.split() == ["False", "False"]


def test_package_faces_export_what_users_call() -> None:
    # load_actor first: it imports the training module, which must not shadow `train`
    out = _run("from wm_encoder import load_encoder, FrozenEncoder, CollectConfig; "
               "from sb3_ext import load_actor, make_mapf_vec_env, PPOConfig, train, ActorPolicy; "
               "print(load_encoder.__module__, FrozenEncoder.__module__, "
               "make_mapf_vec_env.__module__, PPOConfig.__module__, load_actor.__module__, "
               "train.__module__, callable(train), ActorPolicy.__module__)")
    assert out.split() == ["wm_encoder.export", "wm_encoder.export", "sb3_ext.vec_env",
                           "sb3_ext.config", "sb3_ext.loading", "sb3_ext.training", "True",
                           "sb3_ext.evaluate"]


def test_package_faces_load_nothing_heavy_until_used() -> None:
    out = _run("import sys, wm_encoder, sb3_ext; "
               "print('torch' in sys.modules, 'stable_baselines3' in sys.modules)")
    assert out.split() == ["False", "False"]


def test_the_old_name_make_vec_env_still_builds_with_a_deprecation_warning() -> None:
    import sb3_ext
    from sb3_ext import vec_env

    assert "make_vec_env" not in sb3_ext.__all__ and "make_mapf_vec_env" in sb3_ext.__all__
    for old in (sb3_ext.make_vec_env, vec_env.make_vec_env):
        with pytest.warns(DeprecationWarning, match="renamed make_mapf_vec_env"):
            venv = old("ippo", 2, 1, env_options={"max_cycles": 4})
        assert isinstance(venv, vec_env.MapfVecEnv) and venv.num_envs == 2
        venv.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new name does not warn
        vec_env.make_mapf_vec_env("ippo", 2, 1).close()
