"""`PPOConfig`: every option of a PPO training run of `sb3_ext.training`, validated, cited.

One frozen dataclass holds every default in one place. Each field's metadata carries a
description and its source: "thesis <ref>" is the WM-MAPPO thesis (UVic 2024; Table 5.1 for the
PPO values), "SB3" a Stable-Baselines3 default we keep, "ours" our own choice with its reason
(the thesis does not publish the value). Construction raises `ValueError` naming the field and
what it allows, so a bad option never reaches the environment or SB3.

Steps are **agent-steps** throughout, as SB3 counts them: SuperSuit makes every agent one
sub-env, so one step of ``n_envs`` scenes of ``n_agents`` robots is ``n_envs · n_agents``
timesteps of SB3.

**Mixed crowds.** ``n_agents`` may be a list of distinct counts, e.g. ``(10, 20, 40)``: scene k
then has ``agent_counts[k % len(agent_counts)]`` robots (`scene_agents`), all scenes feed one
PPO batch, and one vec-env step is ``sum(scene_agents)`` agent-steps. A one-element list is
the int.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from mapf_common.fields import check_fields, check_known_keys, describe, option
from mapf_env.config import NavigationConfig
from mapf_env.scenarios import check_capacity
from mapf_env.spawn import check_spawnable
from sb3_ext.algos import check_algo, uses_world_model
from sb3_ext.presets import check_preset

ENCODER_PRECISIONS = ("auto", "float32", "bfloat16")
ADVANTAGE_NORMALIZATIONS = ("minibatch", "batch", "agent", "none")
IMITATION_TEACHERS = ("orca-sensor", "heuristic")
"""The controllers a policy can imitate (`sb3_ext.imitation`); both read only a robot's own
observation."""


@dataclass(frozen=True)
class PPOConfig:
    """One PPO run: algorithm, scale, Table 5.1 hyper-parameters and bookkeeping.

    See each field's ``metadata["doc"]`` and ``metadata["source"]``; `describe` lists them.
    """

    # --- what is trained ---------------------------------------------------------------
    algo: str = option(
        "ippo", "'ippo' (local observation only), 'mappo' (centralized critic over all agents' "
        "observations), 'wm-mappo' (actor and critic read local obs + the frozen encoder's "
        "h) or 'wm-local' (local obs with the robot's position + f, the encoder's spatial "
        "feature map at that position, + h, from the same one encoder call per step; it turns "
        "on env option observe_position); see sb3_ext.observations. Default 'ippo': the one "
        "that needs no extra file.", "thesis §5.1; 'wm-local' ours")
    n_agents: int | tuple[int, ...] = option(
        20, "Robots per scene during training: an int, or a list of distinct counts (a mixed "
        "crowd) given round-robin to the scenes, scene k getting the (k mod len)-th count; "
        "n_envs must be at least the number of counts. Every count must fit the arena "
        "(mapf_env's packing bound). Stored as a tuple, a JSON list in config.json.",
        "thesis §5.3 (policies trained on 20 agents); mixed crowds ours")
    encoder_path: str | None = option(
        None, "Frozen-encoder file (wm_encoder.export) for 'wm-mappo' and 'wm-local'; required "
        "there and ignored by the others.", "thesis §4 (pretrained world model)")
    encoder_precision: str = option(
        "auto", "Inference precision of the frozen encoder: 'auto' (bfloat16 where the CPU "
        "runs it natively, AVX512-BF16/AMX; float32 elsewhere), 'float32' or 'bfloat16'. "
        "bfloat16 h is within about 0.5% of float32 h and 1.6-2.5x faster to compute; the "
        "precision used is stored in config.json.", "ours (speed; the thesis trains on a GPU)")
    normalize_h: bool = option(
        True, "WM-MAPPO: feed the policy (h - mean h) * scale, with the mean and scale fitted "
        "on a few random-policy episodes of the training env so that h and the local "
        "observation carry the same total variance (sb3_ext.latent_normalization; stored in "
        "config.json). Raw h is about 50x larger than the observation and WM-MAPPO does not "
        "learn on it. 'wm-local' normalizes its local vector f the same way (fitted on the "
        "same episodes, stored beside h's).", "ours (the thesis concatenates h as it is)")
    preset: str = option(
        "thesis", "The named training recipe the values come from (sb3_ext.presets: 'thesis', "
        "'recommended', 'avoidance' or 'avoidance-imitation'); set by "
        "sb3_ext.config.preset_config and mapf-train --preset, which apply its values. The "
        "fields hold what is run; the name is a record, checked on resume.", "ours")
    env_options: dict = option(
        doc="Options of mapf_env.parallel_env (NavigationConfig fields) besides n_agents; "
        "must be JSON data (stored in config.json).", source="ours", default_factory=dict)

    # --- scale -------------------------------------------------------------------------
    total_steps: int = option(
        2_000_000, "Agent-steps to train for. SB3 collects whole rollouts, so a run stops at "
        "the first multiple of rollout_size = n_steps·sum(scene_agents) (n_steps·n_envs·"
        "n_agents for one count) at or above it.", "ours", 1)
    n_envs: int | None = option(
        None, "Independent scenes stepped together (SB3 sees sum(scene_agents) = "
        "n_envs·n_agents sub-envs). None: by the rule of `default_n_envs`, about "
        "AGENTS_PER_STEP = 160 robots per vec-env step whatever N (8 scenes at N=20, 2 at "
        "N=100; whole rounds of a mixed crowd's counts), so that a PPO update sees about the "
        "same number of agent-steps and a budget gives about the same number of updates at "
        "every N. Stored resolved (an int) in config.json.",
        "ours (8 scenes at N=20: one policy forward and one encoder call per step serve 160 "
        "robots; at N=100, 8 scenes made 1 M agent-steps 10 updates and held-out agent "
        "success 0.20, 2 scenes 1.00)", 1)
    num_cpus: int = option(0, "Worker processes for the scenes (0: all in this process).",
                           "ours", 0)
    n_steps: int = option(
        128, "Rollout length per sub-env before each update: one whole 128-step episode.",
        "ours (= the 128-step episodes of thesis §3.2)", 1)

    # --- PPO, thesis Table 5.1 ---------------------------------------------------------
    clip_range: float = option(0.2, "PPO ratio clip epsilon.", "thesis Table 5.1", 0.0, True)
    gamma: float = option(0.9, "Discount factor.", "thesis Table 5.1", 0.0)
    gae_lambda: float = option(0.9, "GAE lambda.", "thesis Table 5.1", 0.0)
    ent_coef: float = option(1e-4, "Entropy bonus coefficient.", "thesis Table 5.1", 0.0)
    n_epochs: int = option(5, "Epochs over each rollout.", "thesis Table 5.1", 1)
    n_minibatches: int = option(
        2, "Minibatches per epoch: batch_size = rollout_size / n_minibatches.",
        "thesis Table 5.1", 1)
    clip_range_vf: float | None = option(
        0.2, "Value clipping (thesis Eq 5.12: the value loss is clipped): a new value estimate "
        "counts at most this far from the rollout's. The thesis gives no value; 0.2, the "
        "policy clip, is what MAPPO (Yu et al. 2022) uses. It is in return units, so with "
        "normalize_values it acts on normalized returns as in MAPPO. None: no value clipping.",
        "thesis Eq 5.12; value ours (MAPPO's)", 0.0, True)
    # --- ours --------------------------------------------------------------------------
    learning_rate: float = option(
        3e-4, "Adam learning rate (actor and critic share one optimizer in SB3).",
        "ours (SB3's default; the thesis gives none; Adam per thesis Table 5.1)", 0.0, True)
    vf_coef: float = option(0.5, "Weight of the value loss.", "SB3", 0.0)
    max_grad_norm: float = option(0.5, "Gradient-norm clip.", "SB3", 0.0, True)
    width: int = option(
        128, "Hidden width of the Fig 5.2 trunk when there is no h (IPPO, MAPPO): fc1 maps "
        "obs to it and fc2/fc3 keep it. With h (WM-MAPPO) fc1 maps obs to dim(h) and fc2/fc3 "
        "are 2·dim(h) wide, so the default 128 = 2·64 gives all three variants the same hidden "
        "width and almost the same parameter count (34,944 vs 33,984 per trunk).",
        "ours (capacity matching; thesis: 'the same network without h')", 1)
    f_projection: int | None = option(
        None, "'wm-local' only: f (the encoder's 128 spatial channels at the robot's position, "
        "normalized) enters the policy's actor and critic trunks through a learned linear map "
        "to this many values (no bias), trained with the policy while the encoder stays "
        "frozen; the observation is unchanged (sb3_ext.networks). At most the encoder's "
        "spatial_dim. None: f enters as it is (the trunk's first layer reads all 128).",
        "ours (the 128 raw channels swamp the 16-value local observation: wm-local's agent "
        "success 0.61 against IPPO's 1.00, docs/results.md)", 1)
    h_projection: int | None = option(
        None, "'wm-mappo' and 'wm-local': h (normalized) enters the trunks through a learned "
        "linear map to this many values (no bias), trained with the policy; the trunk's "
        "first layer then maps the observation to width - h_projection, so the layers after "
        "the concatenation stay width wide (< width). None: h as it is, and the first layer "
        "maps the observation to dim(h) (thesis Fig 5.2).",
        "ours (the same question as f_projection, for h)", 1)
    log_std_init: float = option(0.0, "Initial log-std of the pre-tanh Gaussian.", "ours")
    normalize_values: bool = option(
        False, "Wrap the env in SB3's VecNormalize(norm_obs=False, norm_reward=True): rewards "
        "divided by a running std of the discounted return. A documented stand-in for "
        "MAPPO's ValueNorm (which normalizes value targets instead); not in the thesis.",
        "ours")
    value_norm: bool = option(
        False, "MAPPO's ValueNorm: the critic learns value targets normalized by running "
        "statistics of the returns (mean and mean square, decay 0.99999 per sample, "
        "debiased), and its outputs are denormalized wherever values enter GAE and "
        "bootstrapping (sb3_ext.value_norm). clip_range_vf then acts on normalized values. "
        "The statistics are part of the policy's weights (policy.pth). Excludes "
        "normalize_values, which scales the rewards instead.",
        "MAPPO (Yu et al. 2022) ValueNorm; not in the thesis")
    advantage_normalization: str = option(
        "minibatch", "How advantages are standardized (mean 0, std 1, epsilon 1e-8) before "
        "the PPO loss: 'minibatch' (SB3: within each minibatch), 'batch' (MAPPO: over the "
        "whole rollout, once before the epochs), 'agent' (per agent, i.e. per SB3 sub-env, "
        "over its n_steps time steps, so that agents in penalty-heavy spots do not dominate "
        "the gradient; needs n_steps >= 2) or 'none' (sb3_ext.normalizing_ppo).",
        "SB3 default 'minibatch'; 'batch' MAPPO (Yu et al. 2022); 'agent' ours")

    # --- imitation warm start (sb3_ext.imitation) --------------------------------------
    imitation_teacher: str | None = option(
        None, "Start PPO from a policy that imitates this controller (DAgger on the training "
        "env, before the first update; sb3_ext.imitation): 'orca-sensor' (the sensor-only "
        "ORCA, mapf_env.orca.sensed) or 'heuristic' (the potential field). Both read only a "
        "robot's own observation. None: PPO starts from a random policy (the thesis).",
        "ours (CADRL and CrowdNav's SARL start RL from imitating ORCA)")
    imitation_steps: int = option(
        160_000, "Agent-steps of demonstrations per warm-start round (whole vec-env steps; "
        "not counted in total_steps): 1,000 steps of the default 160 robots.",
        "ours (measured: docs/training.md)", 1)
    imitation_rounds: int = option(
        3, "Warm-start rounds: the first driven by the teacher (behaviour cloning), each "
        "further one by the policy being fitted with the teacher's labels (DAgger).",
        "ours (measured: docs/training.md)", 1)
    imitation_epochs: int = option(
        30, "Passes over all demonstrations so far after each round.", "ours", 1)
    imitation_log_std: float = option(
        -1.0, "The log-std of the pre-tanh Gaussian the warm start fits the std head to: "
        "the exploration PPO starts from (log_std_init is the one a random start has).",
        "ours")

    # --- bookkeeping -------------------------------------------------------------------
    seed: int = option(0, "Seed of SB3 (torch, numpy) and of the scenes: scene k starts "
                       "from seed + k.", "ours", 0)
    checkpoint_every: int = option(
        100_000, "Agent-steps between checkpoints in out_dir/checkpoints (0: none). Checked "
        "once per vec-env step, i.e. at a multiple of sum(scene_agents).", "ours", 0)
    device: str = option("cpu", "Torch device of the policy. SB3 runs MLP policies fastest "
                         "on the CPU.", "ours")

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_agents", check_agent_mix(self.n_agents))
        if self.n_envs is None:  # the one rule (default_n_envs); an explicit value wins
            object.__setattr__(self, "n_envs", default_n_envs(self.n_agents))
        check_fields(self)
        check_algo(self.algo)
        check_preset(self.preset)
        self._check_normalization()
        if self.n_envs < len(self.agent_counts):
            raise ValueError(f"n_agents={list(self.agent_counts)} needs one scene per count: "
                             f"n_envs must be at least the number of counts "
                             f"({len(self.agent_counts)}), got n_envs={self.n_envs}")
        if self.encoder_precision not in ENCODER_PRECISIONS:
            raise ValueError(f"encoder_precision must be one of {list(ENCODER_PRECISIONS)}, "
                             f"got {self.encoder_precision!r}")
        if uses_world_model(self.algo) and not self.encoder_path:
            raise ValueError(f"algo {self.algo!r} needs encoder_path: a frozen-encoder file "
                             "written by wm_encoder.export.export_encoder (CLI: --encoder)")
        if self.encoder_path is not None and not isinstance(self.encoder_path, str):
            try:  # a pathlib.Path is welcome; it is stored as str (JSON)
                object.__setattr__(self, "encoder_path", os.fspath(self.encoder_path))
            except TypeError as error:
                raise ValueError(f"encoder_path must be a path (str or os.PathLike) or None, "
                                 f"got {self.encoder_path!r}") from error
        for name in ("gamma", "gae_lambda"):
            if getattr(self, name) > 1.0:
                raise ValueError(f"{name}={getattr(self, name)!r} is out of range; allowed "
                                 "[0, 1]")
        rollout = self.rollout_size
        if rollout % self.n_minibatches or rollout // self.n_minibatches < 2:
            raise ValueError(f"n_minibatches={self.n_minibatches} must divide the rollout "
                             f"n_steps·sum(scene_agents)={rollout} into minibatches of >= 2")
        if self.device not in ("cpu", "cuda", "auto") and not self.device.startswith("cuda:"):
            raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:<index>' or 'auto', got "
                             f"{self.device!r}")
        if self.imitation_teacher not in (None, *IMITATION_TEACHERS):
            raise ValueError(f"imitation_teacher must be one of {list(IMITATION_TEACHERS)} or "
                             f"None, got {self.imitation_teacher!r}")
        self._check_projections()
        self._check_env_options()

    def _check_projections(self) -> None:
        if self.f_projection is not None and self.algo != "wm-local":
            raise ValueError(f"f_projection applies to algo 'wm-local' only (the one with f), "
                             f"got algo {self.algo!r}; leave it None")
        if self.h_projection is not None and not uses_world_model(self.algo):
            raise ValueError(f"h_projection applies to algos 'wm-mappo' and 'wm-local' only "
                             f"(the ones with h), got algo {self.algo!r}; leave it None")
        if self.h_projection is not None and self.h_projection >= self.width:
            raise ValueError(f"h_projection={self.h_projection} is out of range; allowed "
                             f"[1, {self.width - 1}] (below width={self.width})")

    def _check_normalization(self) -> None:
        if self.advantage_normalization not in ADVANTAGE_NORMALIZATIONS:
            raise ValueError(f"advantage_normalization must be one of "
                             f"{list(ADVANTAGE_NORMALIZATIONS)}, got "
                             f"{self.advantage_normalization!r}")
        if self.advantage_normalization == "agent" and self.n_steps < 2:
            raise ValueError(f"advantage_normalization='agent' standardizes each agent's "
                             f"n_steps advantages and needs n_steps >= 2, got "
                             f"n_steps={self.n_steps}")
        if self.value_norm and self.normalize_values:
            raise ValueError("value_norm and normalize_values exclude each other (ValueNorm "
                             "normalizes the value targets, normalize_values the rewards): "
                             "set at most one")

    def _check_env_options(self) -> None:
        if not isinstance(self.env_options, dict):
            raise ValueError(f"env_options must be a dict, got {self.env_options!r}")
        if "n_agents" in self.env_options:
            raise ValueError("env_options must not set n_agents: use PPOConfig.n_agents")
        if self.algo == "wm-local":  # f is sampled where the observation says the robot is
            if self.env_options.get("observe_position", True) is not True:
                raise ValueError("algo 'wm-local' samples the map features at the robot's "
                                 "position and needs env_options['observe_position'] = True "
                                 f"(set for it when absent), got "
                                 f"{self.env_options['observe_position']!r}")
            object.__setattr__(self, "env_options",
                               {**self.env_options, "observe_position": True})
        try:
            json.dumps(self.env_options)
        except (TypeError, ValueError) as error:
            raise ValueError(f"env_options must be JSON data (lists, numbers, str, bool), "
                             f"got {self.env_options!r} ({error})") from error
        for count in self.agent_counts:  # ValueError: a bad option, or a count that won't fit
            check_spawnable(self.navigation_for(count))
            check_capacity(self.navigation_for(count))  # a scenario family's own bound

    @property
    def agent_counts(self) -> tuple[int, ...]:
        """The distinct robot counts of the scenes, in the given order: ``(n,)`` for an int."""
        return (self.n_agents,) if isinstance(self.n_agents, int) else self.n_agents

    @property
    def scene_agents(self) -> tuple[int, ...]:
        """Robots of each of the n_envs scenes: scene k has the (k mod len)-th agent count."""
        return scene_sizes(self.agent_counts, self.n_envs)

    @property
    def navigation(self) -> NavigationConfig:
        """The environment's full configuration (defaults filled in) at the largest count."""
        return self.navigation_for(max(self.agent_counts))

    def navigation_for(self, n_agents: int) -> NavigationConfig:
        """The environment's full configuration with `n_agents` robots (the other options)."""
        options = {k: v for k, v in self.env_options.items() if k != "render_mode"}
        return NavigationConfig.from_options(n_agents=n_agents, **options)

    @property
    def rollout_size(self) -> int:
        """Agent-steps per rollout: n_steps · sum(scene_agents) (n_steps·n_envs·n_agents)."""
        return self.n_steps * sum(self.scene_agents)

    @property
    def batch_size(self) -> int:
        """SB3's minibatch size: rollout_size / n_minibatches (thesis: 2 minibatches)."""
        return self.rollout_size // self.n_minibatches

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, as stored in config.json (an agent mix as a list)."""
        data = dataclasses.asdict(self)
        if not isinstance(self.n_agents, int):
            data["n_agents"] = list(self.n_agents)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PPOConfig:
        """Inverse of `to_dict`; unknown keys raise `ValueError` listing the known ones."""
        if not isinstance(data, dict):
            raise ValueError(f"a PPOConfig dict is needed, got {type(data).__name__}")
        check_known_keys(cls, data, "PPOConfig keys")
        return cls(**data)

    def describe(self) -> dict[str, dict[str, Any]]:
        """Each field's value, description and source (`mapf_common.fields.describe`)."""
        return describe(self)


AGENTS_PER_STEP = 160
"""Robots per vec-env step that `default_n_envs` aims at: 8 scenes of the thesis' 20 robots."""


def default_n_envs(n_agents: int | Sequence[int], agents_per_step: int = AGENTS_PER_STEP
                   ) -> int:
    """Scenes per vec env so that one step has about `agents_per_step` robots, whatever N.

    The one rule of rollout size (`PPOConfig.n_envs` None, ``mapf-train`` without
    ``--n-envs``, `mapf_experiment.stages.scenes_for`): a PPO update then sees about
    ``n_steps · agents_per_step`` agent-steps at every N, and a fixed agent-step budget gives
    about the same number of updates. One count N gets ``max(1, round(agents_per_step / N))``
    scenes (8 at N = 20, 2 at N = 100); a mixed crowd (several counts, one scene of each in
    turn) gets whole rounds of its counts: 10/20/40 gets ``round(160 / 70) = 2`` rounds, 6
    scenes, 140 robots.
    """
    if isinstance(n_agents, int):
        return max(1, round(agents_per_step / n_agents))
    counts = tuple(n_agents)
    rounds = max(1, round(agents_per_step / sum(counts)))
    return rounds * len(counts)


def scene_sizes(agent_counts: Sequence[int], n_envs: int) -> tuple[int, ...]:
    """Robots of each of `n_envs` scenes: scene k gets ``agent_counts[k % len(agent_counts)]``.

    The one round-robin rule of a mixed crowd (`PPOConfig.scene_agents`,
    `sb3_ext.vec_env.make_mapf_vec_env`).
    """
    return tuple(agent_counts[k % len(agent_counts)] for k in range(n_envs))


def check_agent_mix(value: Any) -> int | tuple[int, ...]:
    """`PPOConfig.n_agents` normalized: an int, or a tuple of >= 2 distinct counts.

    ValueError naming n_agents for anything else (bools and floats such as 20.0 included).
    """
    def is_count(item: Any) -> bool:
        return isinstance(item, int) and not isinstance(item, bool) and item >= 1

    allowed = "n_agents must be an int >= 1 or a list of distinct ints >= 1"
    if is_count(value):
        return value
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ValueError(f"{allowed}, got {value!r}")
    counts = tuple(value)
    if not counts:
        raise ValueError(f"{allowed}, got an empty list")
    bad = [item for item in counts if not is_count(item)]
    if bad:
        raise ValueError(f"{allowed}, got {list(counts)!r}: {', '.join(map(repr, bad))} "
                         f"{'is' if len(bad) == 1 else 'are'} not an int >= 1")
    repeated = sorted({c for c in counts if counts.count(c) > 1})
    if repeated:
        raise ValueError(f"{allowed}, got {list(counts)}: {repeated} repeated")
    return counts[0] if len(counts) == 1 else counts


def preset_config(preset: str = "thesis", **overrides: Any) -> PPOConfig:
    """A `PPOConfig` of `preset`, then `overrides` (PPOConfig fields) on top.

    ``env_options`` in `overrides` are merged over the preset's env options (a key given there
    wins); every other override replaces the preset's value. ValueError for an unknown preset
    or, from `PPOConfig`, a bad value.
    """
    recipe = check_preset(preset)
    env_options = {**recipe.env_options, **dict(overrides.pop("env_options", None) or {})}
    values = {**recipe.ppo_values, **overrides}
    return PPOConfig(preset=preset, env_options=env_options, **values)


def preset_deviations(config: PPOConfig) -> dict[str, tuple[Any, Any]]:
    """Where `config` differs from its own preset: ``{option: (preset value, config value)}``.

    Options are named as in `Deviation.option`; empty when the config is its preset exactly
    (`SCALE_FIELDS` are not compared: what is trained and at what scale is not the recipe).
    """
    recipe = preset_config(config.preset)
    ours, theirs = config.to_dict(), recipe.to_dict()
    differences: dict[str, tuple[Any, Any]] = {}
    env_defaults = NavigationConfig().describe()
    for name in sorted(set(ours["env_options"]) | set(theirs["env_options"])):
        default = env_defaults.get(name, {}).get("value")  # render_mode: no default, None
        mine = ours["env_options"].get(name, default)
        wanted = theirs["env_options"].get(name, default)
        if mine != wanted:
            differences[f"env_options.{name}"] = (wanted, mine)
    for name in sorted(set(ours) - SCALE_FIELDS):
        if ours[name] != theirs[name]:
            differences[name] = (theirs[name], ours[name])
    return differences


SCALE_FIELDS: frozenset[str] = frozenset({
    "algo", "n_agents", "encoder_path", "encoder_precision", "env_options", "total_steps",
    "n_envs", "num_cpus", "seed", "checkpoint_every", "device", "preset"})
"""`PPOConfig` fields that say what is trained and at what scale, not how: every other field
(and every env option) is part of the recipe that `preset_deviations` compares."""
