"""The named budgets of the thesis experiment: how much of everything `pipeline` runs.

One frozen dataclass, `Budget`, holds every scale knob of the pipeline, so that the budgets
differ in numbers only and a results file can record exactly what was run:

| budget | for | world model | policies (N = train_agents) | sweep |
|---|---|---|---|---|
| ``smoke`` | the CI test, ~30 s | 128 maps, 8 steps | N = 4, 2 rollouts | N = 4, 8 × 4 |
| ``cpu`` | ~1 h on 2 cores | 24,576 maps, 1,500 steps | N = 20, 1.5 M, 2 seeds | 20…100 × 32 |
| ``large-n`` | Fig 5.3, ~1 h | as ``cpu`` | N = 20 and 10/20/40, 1 M, recommended | 20…140 × 64 |
| ``families-smoke`` | CI, ~50 s | 2 families, 64 maps | N = 4, 2 seeds | 4, capacity × 2 |
| ``families`` | context | 5 families, 12,800 maps | 4 × N = 20 and a mix, 1 M, 3 seeds | to cap. |
| ``full`` | thesis scale | 1,032,192 maps, 100 k steps | N = 20, 20 M, 5 seeds | 20…100 × 128 |

Thesis references: policies are trained on 20 agents and tested on 20…100 agents over 128
unseen episodes (§5.3); the Fig 5.3 analogue trains on 20/40/60/80/100 agents
(``return_agents``); the world-model data are random-policy rollouts of N = 2..64 (§3.2);
the autoencoder trains for about 100 k steps (§4.3). The ``cpu`` numbers are ours, sized so
that the whole pipeline fits an hour here (measured stage times are in docs/experiment.md).

``large-n`` is the Fig 5.3 experiment of training at large N: every policy uses the
``recommended`` preset (`sb3_ext.presets`); each variant is trained from scratch at N = 20 …
100 (and with the ``thesis`` preset at 20 and 40), each evaluated at its N over 128 episodes;
the N = 20 and the mixed-crowd (10/20/40 robots in one batch) policies are swept to 140. Its
world model is the ``cpu`` budget's (same data and autoencoder settings).

``families`` asks where global context helps: one world model trained on the maps
of every scenario family (`mapf_env.SCENARIOS`: N = 2…64 as in §3.2, and ``dense`` at its
capacity), then per family ``open``, ``obstacles``, ``bottleneck`` and ``rooms`` (``dense`` is
``open`` at its capacity, 150 robots: the top of ``open``'s sweep) IPPO, MAPPO, WM-MAPPO and
``wm-local`` trained on 20 robots with the ``recommended`` preset, IPPO and ``wm-local`` also
on the mixed crowd 10/20/40, each with 3 seeds, swept at N = 20, 60 and the family's capacity
over 128 episodes, with ``wm-local``'s context zeroed and taken from another scene as
evaluation-only ablations (`family_budget`, `mapf_experiment.family_report`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

import mapf_env
from sb3_ext.algos import ALGOS, THESIS_ALGOS, WORLD_MODEL_ALGOS
from sb3_ext.presets import check_preset
from wm_encoder.config import COLLECT_PRESETS, CollectConfig


@dataclass(frozen=True)
class Budget:
    """The scale of one experiment run (see the module table). Validated on construction."""

    name: str
    collect: CollectConfig = field(metadata={"doc": "World-model data: random-policy rollouts."})
    autoencoder_steps: int = field(metadata={"doc": "Autoencoder optimizer steps (each)."})
    autoencoder_batch: int = field(metadata={"doc": "Maps per autoencoder step."})
    train_agents: int = field(metadata={"doc": "N the swept policies are trained on (20)."})
    ppo_steps: int = field(metadata={"doc": "Agent-steps per policy trained on train_agents."})
    seeds: tuple[int, ...] = field(metadata={"doc": "Training seeds of the swept policies."})
    eval_agents: tuple[int, ...] = field(metadata={"doc": "N of the generalization sweep."})
    eval_episodes: int = field(metadata={"doc": "Episodes per N and controller."})
    return_agents: tuple[int, ...] = field(
        metadata={"doc": "Fig 5.3 analogue: train at each N and evaluate at the same N "
                         "(empty: skip). train_agents reuses the swept policy."})
    return_ppo_steps: int = field(metadata={"doc": "Agent-steps per Fig 5.3 policy."})
    return_seeds: tuple[int, ...] = field(metadata={"doc": "Training seeds of Fig 5.3."})
    n_envs: int = field(default=8, metadata={
        "doc": "Scenes per PPO vec env at train_agents; fewer at larger N "
               "(mapf_experiment.stages.scenes_for: the same agents per update)."})
    ablations: bool = field(
        default=True, metadata={"doc": "Evaluate WM-MAPPO with h = 0, with a shuffled scene's "
                                       "h, and trained on the no-skip encoder."})
    env_options: dict = field(default_factory=dict,
                              metadata={"doc": "mapf_env options of every stage."})
    preset: str = field(default="thesis", metadata={
        "doc": "Training recipe of every policy (sb3_ext.presets), unless said otherwise."})
    thesis_return_agents: tuple[int, ...] = field(default=(), metadata={
        "doc": "Fig 5.3 runs also trained with the 'thesis' preset at these N (when preset "
               "is another), to show what the thesis' values do at each N."})
    mixed_agents: tuple[int, ...] = field(default=(), metadata={
        "doc": "Also train each variant on scenes of these robot counts in one batch "
               "(sb3_ext mixed-crowd vec env) and sweep it beside the N = train_agents "
               "policies (empty: none)."})
    return_eval_episodes: int = field(default=0, metadata={
        "doc": "Episodes per Fig 5.3 policy at its N (0: eval_episodes)."})
    algos: tuple[str, ...] = field(default=THESIS_ALGOS, metadata={
        "doc": "The trained variants (sb3_ext.algos.ALGOS; default the thesis' three)."})
    mixed_algos: tuple[str, ...] = field(default=(), metadata={
        "doc": "The variants also trained on mixed_agents (empty: every one of algos)."})
    context_ablations: tuple[str, ...] = field(default=(), metadata={
        "doc": "World-model variants of algos also evaluated with their context zeroed "
               "(h_mode 'zeros': h and wm-local's f) and taken from another scene "
               "('shuffled'); evaluation only (ablations adds wm-mappo's and trains the "
               "no-skip encoder)."})
    filtered_algos: tuple[str, ...] = field(default=("ippo",), metadata={
        "doc": "Trained variants also swept behind the safety filter (mapf_env.safety_filter;"
               " those of algos; evaluation only)."})
    families: tuple[str, ...] = field(default=(), metadata={
        "doc": "Scenario families (mapf_env.SCENARIOS), each trained and swept in "
               "out/<family>/ on one world model shared by all (`family_budget`); each "
               "family's sweep is eval_agents below its capacity, then the capacity "
               "(empty: one experiment on env_options)."})

    def __post_init__(self) -> None:
        positive = ("autoencoder_steps", "autoencoder_batch", "train_agents", "ppo_steps",
                    "eval_episodes", "return_ppo_steps", "n_envs")
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        for name in ("seeds", "eval_agents", "return_agents", "return_seeds",
                     "thesis_return_agents", "mixed_agents"):
            value = getattr(self, name)
            if not isinstance(value, tuple) or not all(
                    isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
                raise ValueError(f"{name} must be a tuple of ints >= 0, got {value!r}")
            if len(set(value)) != len(value):
                raise ValueError(f"{name} holds duplicates: {value!r}")
        if not self.seeds or not self.eval_agents:
            raise ValueError("seeds and eval_agents must not be empty")
        if self.return_agents and not self.return_seeds:
            raise ValueError("return_agents needs at least one return_seeds entry")
        if self.ablations and len(self.seeds) < 1:
            raise ValueError("ablations need at least one training seed")
        if not isinstance(self.return_eval_episodes, int) or self.return_eval_episodes < 0:
            raise ValueError(f"return_eval_episodes must be an int >= 0, got "
                             f"{self.return_eval_episodes!r}")
        if len(self.mixed_agents) == 1 or 0 in self.mixed_agents:
            raise ValueError(f"mixed_agents must hold >= 2 robot counts >= 1 (or none), got "
                             f"{self.mixed_agents!r}")
        check_preset(self.preset)
        if (not self.algos or len(set(self.algos)) != len(self.algos)
                or not set(self.algos) <= set(ALGOS)):
            raise ValueError(f"algos must be distinct names of {list(ALGOS)}, got "
                             f"{self.algos!r}")
        if self.ablations and "wm-mappo" not in self.algos:
            raise ValueError("ablations need 'wm-mappo' in algos (its h is ablated)")
        if (len(set(self.filtered_algos)) != len(self.filtered_algos)
                or not set(self.filtered_algos) <= set(ALGOS)):
            raise ValueError(f"filtered_algos must be distinct names of {list(ALGOS)}, got "
                             f"{self.filtered_algos!r}")
        if self.mixed_algos and (not self.mixed_agents or not set(self.mixed_algos)
                                 <= set(self.algos)
                                 or len(set(self.mixed_algos)) != len(self.mixed_algos)):
            raise ValueError(f"mixed_algos must be distinct names of algos {list(self.algos)} "
                             f"and needs mixed_agents, got {self.mixed_algos!r}")
        if (not set(self.context_ablations) <= set(self.algos) & set(WORLD_MODEL_ALGOS)
                or len(set(self.context_ablations)) != len(self.context_ablations)):
            raise ValueError(f"context_ablations must be distinct world-model variants of algos "
                             f"{[a for a in self.algos if a in WORLD_MODEL_ALGOS]}, got "
                             f"{self.context_ablations!r}")
        self._check_families()
        if not isinstance(self.collect, CollectConfig):
            raise ValueError(f"collect must be a CollectConfig, got {type(self.collect)}")

    def _check_families(self) -> None:
        unknown = [name for name in self.families if name not in mapf_env.SCENARIOS]
        if unknown or len(set(self.families)) != len(self.families):
            raise ValueError(f"families must be distinct scenario families from "
                             f"{sorted(mapf_env.SCENARIOS)}, got {self.families!r}")
        if "scenario" in self.env_options and self.families:
            raise ValueError("env_options must not set 'scenario' when families are given "
                             "(each family sets its own)")
        largest = max((self.train_agents, *self.mixed_agents))
        for family in self.families:
            capacity = family_capacity(self, family)
            if capacity < largest:
                raise ValueError(f"family {family!r} holds {capacity} robots, fewer than the "
                                 f"{largest} trained on (train_agents, mixed_agents)")

    @property
    def trained_mixed(self) -> tuple[str, ...]:
        """The variants trained on mixed_agents: mixed_algos, or all of algos (none without)."""
        return (self.mixed_algos or self.algos) if self.mixed_agents else ()

    @property
    def return_episodes(self) -> int:
        """Episodes per Fig 5.3 policy: return_eval_episodes, or eval_episodes when 0."""
        return self.return_eval_episodes or self.eval_episodes

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data (stored in the experiment folder's budget.json)."""
        data = dataclasses.asdict(self)
        data["collect"] = self.collect.to_dict()
        return data


def family_capacity(budget: Budget, family: str) -> int:
    """The most robots scenario `family` spawns with the budget's env_options (max_agents)."""
    options = {**budget.env_options, "scenario": family}
    return mapf_env.max_agents(mapf_env.NavigationConfig.from_options(**options))


def family_budget(budget: Budget, family: str) -> Budget:
    """The budget of one scenario family of `budget`: its policies, sweep and results.

    The same numbers on env_options + ``scenario=family``, named "<budget>/<family>", with no
    families of its own; its sweep is the budget's eval_agents below the family's capacity
    (`family_capacity`), then the capacity itself, so every family is swept to its maximum N.
    """
    capacity = family_capacity(budget, family)
    sweep = (*(n for n in budget.eval_agents if n < capacity), capacity)
    return dataclasses.replace(budget, name=f"{budget.name}/{family}", families=(),
                               env_options={**budget.env_options, "scenario": family},
                               eval_agents=sweep)


def budget_field_defaults() -> dict[str, Any]:
    """The JSON form of every `Budget` field that has a default (as in budget.json)."""
    defaults = {}
    for f in dataclasses.fields(Budget):
        if f.default is not dataclasses.MISSING:
            defaults[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            defaults[f.name] = f.default_factory()
    return json.loads(json.dumps(defaults))


CPU_WORLD_MODEL: dict[str, Any] = {
    "collect": CollectConfig(agent_counts=(2, 4, 8, 16, 24, 32, 48, 64), episodes_per_count=24,
                             steps_per_episode=128, episodes_per_shard=8),
    "autoencoder_steps": 1500, "autoencoder_batch": 64}
"""The world model of the ``cpu`` and ``large-n`` budgets (the same data and autoencoder)."""

BUDGETS: dict[str, Budget] = {
    "smoke": Budget(
        name="smoke",
        collect=CollectConfig(agent_counts=(2, 4), episodes_per_count=4, steps_per_episode=16,
                              episodes_per_shard=2),
        autoencoder_steps=8, autoencoder_batch=16,
        train_agents=4, ppo_steps=2 * 128 * 2 * 4, seeds=(0,),
        eval_agents=(4, 8), eval_episodes=4,
        return_agents=(4, 6), return_ppo_steps=128 * 2 * 6, return_seeds=(0,), n_envs=2),
    "cpu": Budget(
        name="cpu",
        **CPU_WORLD_MODEL,
        train_agents=20, ppo_steps=1_500_000, seeds=(0, 1),
        eval_agents=(20, 40, 60, 80, 100), eval_episodes=32,
        return_agents=(20, 40, 60, 80, 100), return_ppo_steps=1_000_000, return_seeds=(0,)),
    "large-n": Budget(
        name="large-n",
        **CPU_WORLD_MODEL,
        train_agents=20, ppo_steps=1_000_000, seeds=(0,),
        eval_agents=(20, 40, 60, 80, 100, 120, 140), eval_episodes=64,
        return_agents=(20, 40, 60, 80, 100), return_ppo_steps=1_000_000, return_seeds=(0,),
        ablations=False, preset="recommended", thesis_return_agents=(20, 40),
        mixed_agents=(10, 20, 40), return_eval_episodes=128),
    "families-smoke": Budget(
        name="families-smoke",
        collect=CollectConfig(agent_counts=(2, 4), episodes_per_count=2, steps_per_episode=8,
                              episodes_per_shard=2, scenarios=("open", "bottleneck")),
        autoencoder_steps=8, autoencoder_batch=16,
        train_agents=4, ppo_steps=2 * 128 * 2 * 4, seeds=(0, 1),
        eval_agents=(4,), eval_episodes=2, return_agents=(), return_ppo_steps=1,
        return_seeds=(), n_envs=2, ablations=False, algos=("ippo", "wm-local"),
        mixed_agents=(2, 4), mixed_algos=("wm-local",), context_ablations=("wm-local",),
        families=("open", "bottleneck")),
    "families": Budget(
        name="families",
        collect=CollectConfig(agent_counts=(2, 4, 8, 16, 32, 64), episodes_per_count=8,
                              steps_per_episode=64, episodes_per_shard=8,
                              scenarios=("open", "dense", "obstacles", "bottleneck", "rooms")),
        autoencoder_steps=1500, autoencoder_batch=64,
        train_agents=20, ppo_steps=1_000_000, seeds=(0, 1, 2),
        eval_agents=(20, 60), eval_episodes=128, return_agents=(), return_ppo_steps=1,
        return_seeds=(), ablations=False, preset="recommended",
        algos=("ippo", "mappo", "wm-mappo", "wm-local"), mixed_agents=(10, 20, 40),
        mixed_algos=("ippo", "wm-local"), context_ablations=("wm-local",),
        families=("open", "obstacles", "bottleneck", "rooms")),
    "full": Budget(
        name="full",
        collect=COLLECT_PRESETS["thesis"],
        autoencoder_steps=100_000, autoencoder_batch=64,
        train_agents=20, ppo_steps=20_000_000, seeds=(0, 1, 2, 3, 4),
        eval_agents=(20, 40, 60, 80, 100), eval_episodes=128,
        return_agents=(20, 40, 60, 80, 100), return_ppo_steps=20_000_000,
        return_seeds=(0, 1, 2)),
}


def get_budget(name: str) -> Budget:
    """The preset `name` ("smoke", "cpu" or "full"); ValueError listing them otherwise."""
    if name not in BUDGETS:
        raise ValueError(f"unknown budget {name!r}; choose one of {list(BUDGETS)}")
    return BUDGETS[name]
