"""Named training recipes: the thesis' values, the setting that learns at any N, avoidance.

A preset is a set of `PPOConfig` values and environment options (``env_options``, the reward
weights of `mapf_env.config.NavigationConfig`) applied together; `sb3_ext.config.preset_config`
builds a `PPOConfig` from one, with explicit arguments on top, and records the preset's name in
``PPOConfig.preset`` (so config.json says which recipe a run started from, and a resume with
another preset is refused). This module holds the recipes as data and imports no config, so
that `PPOConfig` can check its ``preset`` against them. The reward *definition* stays in
`mapf_env.rewards`; a preset only chooses weights.

- ``thesis``: Table 3.1 rewards and Table 5.1 PPO values, i.e. every default of `PPOConfig`
  and `NavigationConfig` (nothing overridden).
- ``recommended``: the thesis' values except for the deviations listed in its
  ``deviations``, each with the reason and the measurement behind it (docs/training.md, "Training at
  large N").
- ``avoidance``: robots that avoid each other: Long et al. 2018's objective (a contact ends
  the robot's attempt) scaled to our world, unit-scale observations and a near-miss cost.
- ``avoidance-imitation``: ``avoidance``, with PPO starting from a policy that imitates the
  sensor-only ORCA (`sb3_ext.imitation`) and the two inputs ORCA reads beyond one scan (the
  previous scan, the robot's own velocity).

Every deviation names the field, the thesis value and the new one, so a report can print them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Deviation:
    """One value a preset changes: where it lives, the thesis value, the new value, and why."""

    option: str
    """``"env_options.<name>"`` for an environment option, else the `PPOConfig` field."""
    thesis: Any
    value: Any
    reason: str


@dataclass(frozen=True)
class Preset:
    """A named recipe: `PPOConfig` values and env options, each deviation documented."""

    name: str
    description: str
    deviations: tuple[Deviation, ...] = field(default_factory=tuple)

    @property
    def ppo_values(self) -> dict[str, Any]:
        """The `PPOConfig` fields this preset sets (besides env_options)."""
        return {d.option: d.value for d in self.deviations
                if not d.option.startswith("env_options.")}

    @property
    def env_options(self) -> dict[str, Any]:
        """The environment options this preset sets."""
        return {d.option.removeprefix("env_options."): d.value for d in self.deviations
                if d.option.startswith("env_options.")}


AVOIDANCE: tuple[Deviation, ...] = (
    Deviation(
        "env_options.observation_units", "world", "unit",
        "In world units a LIDAR reading moves within [0, 0.1] while the goal displacement "
        "spans [-2, 2]: a freshly initialised network hardly sees a neighbour and PPO "
        "does not grow those weights within a few million steps. Measured "
        "(benchmarks/bench_avoidance.py, IPPO from scratch at N=20 on open, 1.5 M "
        "agent-steps, seed 0, 64 held-out episodes): with the contact that ends the "
        "attempt, collision-free agent success 0.61 in world units and 0.68 in unit "
        "ones (contact steps per robot 1.66 and 0.66); alone, 0.62 and 0.64."),
    Deviation(
        "env_options.contact_response", "none", "respawn",
        "A contact that costs a little per step and ends nothing teaches pushing: every "
        "policy trained on the thesis' objective reaches its goal by pushing (0.62 "
        "collision-free agent success at N=20). Long et al. (ICRA 2018) end a robot's "
        "attempt at its first contact, and so does this preset in training (evaluation "
        "keeps 'none')."),
    Deviation(
        "env_options.contact_end_reward", -10.0, -15.0,
        "Long et al.'s -15 for the contact that ends the attempt, against their +15 "
        "arrival."),
    Deviation(
        "env_options.goal_reward", 10.0, 15.0, "Long et al.'s +15 for arriving."),
    Deviation(
        "env_options.progress_weight", 1.0, 15.0,
        "Long et al.'s 2.5 per metre of progress with 0.12 m robots is 0.3 per robot "
        "radius; ours is 1 per world unit with 0.02 robots, 0.02 per radius (both robots "
        "top out at 8-10 radii per second). At weight 1 a step of full progress earns "
        "0.019 against a -15 contact, and PPO learns to stand still: collision-free "
        "agent success 0.04 with Long et al.'s raw weights (with three scans and the "
        "own velocity), 0.61 with the progress scaled (same measurement as above)."),
    Deviation(
        "env_options.collision_reward", -1.0, 0.0,
        "Long et al. have no per-step contact cost: the contact ends the attempt and "
        "costs contact_end_reward once."),
    Deviation(
        "env_options.near_miss_penalty", 0.0, 0.3,
        "About one step of full progress at weight 15 for each step a ray reads a gap "
        "under two radii (near_miss_distance 0.06; JaxNav and GA3C-CADRL shape near "
        "misses too): 0.71 against 0.68 without (same measurement as above)."),
    Deviation(
        "env_options.near_miss_distance", None, 0.06,
        "A LIDAR reading of 0.06 from the centre is a gap of two radii (0.04)."),
)
"""The ``avoidance`` preset's deviations (the objective and observation scale), which
``avoidance-imitation`` keeps."""


PRESETS: dict[str, Preset] = {
    "thesis": Preset(
        "thesis", "The thesis' Table 3.1 rewards and Table 5.1 PPO values (every default)."),
    "recommended": Preset(
        "recommended",
        "The thesis' values with the collision penalty scaled to the progress term, so that "
        "PPO learns from scratch at 20-140 robots (docs/training.md, 'Training at large N').",
        (Deviation(
            "env_options.collision_reward", -1.0, -0.1,
            "The thesis' -1 per step in contact is 50x the largest progress a step can earn "
            "(terminal speed 0.19 x dt 0.1 = 0.019), and a robot's whole episode of progress is "
            "about its start distance (~1), while a random policy already spends 1.4 (N=40) "
            "to 5.1 (N=100) steps per episode in contact: PPO does not learn to cross the "
            "crowd and drifts to moving less. Measured (docs/training.md 'Training at large N', "
            "benchmarks/bench_large_n.py; IPPO from scratch, 1 M agent-steps, seed 0, 32 "
            "held-out episodes): held-out agent success with the thesis' -1 is 0.74 at N=40 "
            "(training episodes at 0.33 after 1 M; 0.13 in a run that differed only in "
            "torch's thread count: it learns slowly and unevenly there) and 0.03 at N=100; "
            "with -0.1 it is 1.00 at both (training episodes at 0.9 from 0.39 M and 0.49 M "
            "agent-steps). -0.3 also reaches 1.00 but "
            "later at N=100 (0.72 M); -0.1 still makes one contact step cost five steps of "
            "full progress. Value normalization, VecNormalize, per-agent advantages, an "
            "entropy bonus of 0.01 and VMAS-style shared progress do not learn at N=100 with "
            "-1."),),
    ),
    "avoidance": Preset(
        "avoidance",
        "Long et al. 2018's objective (a contact ends the robot's attempt; arrival and "
        "contact worth +-15 against dense progress) in our world's units, with every "
        "observation value on a unit scale and a near-miss cost (docs/training.md, 'Training "
        "robots that avoid each other').",
        AVOIDANCE,
    ),
    "avoidance-imitation": Preset(
        "avoidance-imitation",
        "The avoidance objective, with PPO starting from a policy that imitates the "
        "sensor-only ORCA (DAgger, sb3_ext.imitation), which sees what ORCA sees: the previous "
        "LIDAR scan and its own velocity (docs/training.md, 'Training robots that avoid each "
        "other').",
        (*AVOIDANCE,
         Deviation(
            "imitation_teacher", None, "orca-sensor",
            "PPO from a random start learns to arrive long before it learns to give way: with "
            "the avoidance objective it stops at 0.71 collision-free agent success at N=20 "
            "(0.37 at 60), below the heuristic (0.78, 0.51), and longer training does not "
            "help. Starting from a DAgger imitation of the sensor-only ORCA (3 rounds of "
            "160,000 agent-steps; CADRL and CrowdNav's SARL start from imitating ORCA too), "
            "PPO keeps what ORCA does and improves on it. Measured (benchmarks/"
            "bench_avoidance.py, IPPO at N=20 on open, 1.5 M agent-steps after the warm start, "
            "seed 0, 64 held-out episodes): collision-free agent success 0.98 / 0.85 / 0.65 "
            "at N = 20 / 60 / 100 (the sensor-only ORCA 0.97 / 0.82 / 0.61; the imitation "
            "alone, before PPO, 0.96 / 0.81 / 0.59)"),
         Deviation(
            "env_options.lidar_history", 1, 2,
            "The sensor-only ORCA reads the previous scan to estimate where its neighbours are "
            "going; a policy that imitates it needs the same input"),
         Deviation(
            "env_options.observe_velocity", False, True,
            "The sensor-only ORCA derives its own velocity from the change of its goal vector "
            "and the force it applied; the policy is given it directly"),
         ),
    ),
}
"""Every preset by name."""


def check_preset(name: str) -> Preset:
    """The preset `name`; ValueError listing the presets otherwise."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {list(PRESETS)}")
    return PRESETS[name]
