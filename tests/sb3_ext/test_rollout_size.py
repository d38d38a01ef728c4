"""One rule for rollout size (issue 23, item 6): scenes per vec env ≈ 160 robots / N.

`PPOConfig`, ``mapf-train`` and the experiment pipeline take the number of scenes from
`sb3_ext.config.default_n_envs` unless it is given.
"""

from __future__ import annotations

import pytest

from sb3_ext import cli
from sb3_ext.config import AGENTS_PER_STEP, PPOConfig, default_n_envs


def _cli_config(*argv: str) -> PPOConfig:
    return cli.build_config(cli.build_parser().parse_args([*argv, "--out", "unused"]))


def test_the_rule_keeps_agents_per_step_about_constant() -> None:
    assert AGENTS_PER_STEP == 160
    assert default_n_envs(20) == 8 and default_n_envs(100) == 2 and default_n_envs(40) == 4
    assert default_n_envs(500) == 1  # never 0 scenes
    assert default_n_envs((10, 20, 40)) == 6  # two whole rounds of 70 robots
    assert default_n_envs((100, 150)) == 2  # at least one scene of each count
    for n in (10, 20, 60, 100, 150):
        assert abs(default_n_envs(n) * n - AGENTS_PER_STEP) <= n / 2


@pytest.mark.parametrize(("n_agents", "scenes"), [(20, 8), (100, 2), ((10, 20, 40), 6)])
def test_ppo_config_and_mapf_train_default_by_the_rule(n_agents: int | tuple[int, ...],
                                                       scenes: int) -> None:
    assert PPOConfig(n_agents=n_agents).n_envs == scenes
    counts = [n_agents] if isinstance(n_agents, int) else list(n_agents)
    config = _cli_config("--agents", *map(str, counts), "--preset", "recommended")
    assert config.n_envs == scenes
    assert config.to_dict()["n_envs"] == scenes  # config.json stores the number, not None


def test_an_explicit_n_envs_wins() -> None:
    assert PPOConfig(n_agents=100, n_envs=8).n_envs == 8
    assert _cli_config("--agents", "100", "--n-envs", "8").n_envs == 8
    assert _cli_config("--agents", "20", "--n-envs", "1").n_envs == 1
    with pytest.raises(ValueError, match="n_envs must be an int or None"):
        PPOConfig(n_envs=2.0)
    with pytest.raises(ValueError, match=r"n_envs=0 is out of range; allowed \[1, inf\)"):
        PPOConfig(n_envs=0)


def test_help_says_the_rule(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["--help"])
    shown = " ".join(capsys.readouterr().out.split())
    assert ("--n-envs N_ENVS scenes stepped together (default None: by the rule of "
            "sb3_ext.config.default_n_envs, about 160 robots per step whatever --agents: 8 "
            "scenes at 20 robots, 2 at 100") in shown
    assert "A value given here wins" in shown
