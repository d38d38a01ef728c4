"""Configuration of the world model: data collection, the autoencoder and its training.

Three frozen, validated dataclasses hold every default in one place, each cited: "thesis
§x" is the WM-MAPPO thesis (UVic 2024), "ours" our own choice with its reason. Construction
raises `ValueError` naming the field and the allowed range.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from mapf_common.fields import check_fields, check_known_keys, describe, option


@dataclass(frozen=True)
class CollectConfig:
    """What `wm_encoder.collect` records: random-action rollouts of `mapf_env`."""

    agent_counts: tuple[int, ...] = option(
        tuple(range(2, 65)), "Numbers of robots to collect, one group of episodes each.",
        "thesis §3.2 (N = 2..64)")
    episodes_per_count: int = option(128, "Episodes per number of robots.", "thesis §3.2", 1)
    steps_per_episode: int = option(128, "Steps (and recorded maps) per episode.",
                                    "thesis §3.2", 1)
    episodes_per_shard: int = option(
        16, "Episodes per shard file: the unit of atomic writing and of resuming.", "ours", 1)
    seed: int = option(0, "Root seed; every episode's seed derives from it, N and the "
                       "episode index.", "ours", 0)
    occupancy_cells: int = option(
        8, "Side of the coarse occupancy grid recorded as probe ground truth.", "ours", 1)
    env_options: dict = option(
        doc="Options passed to mapf_env.parallel_env (besides n_agents, max_cycles, scenario).",
        source="ours", default_factory=dict)
    scenarios: tuple[str, ...] = option(
        ("open",), "Scenario families (mapf_env.scenarios.SCENARIOS) to collect, one after "
        "another, each with its own groups of episodes: every N of agent_counts, except "
        "'dense', which is collected at its capacity mapf_env.max_agents only (below it, it is "
        "the open map). An N above a generated family's capacity is refused before any work. "
        "The default keeps the collection of before families, bit for bit.", "ours")

    def __post_init__(self) -> None:
        check_fields(self)
        counts = tuple(self.agent_counts)
        if not counts or any(not isinstance(n, int) or isinstance(n, bool) or n < 1
                             for n in counts):
            raise ValueError(f"agent_counts must be a non-empty sequence of ints >= 1, got "
                             f"{self.agent_counts!r}")
        if len(set(counts)) != len(counts):
            raise ValueError(f"agent_counts must not repeat, got {counts}")
        object.__setattr__(self, "agent_counts", counts)
        if not isinstance(self.env_options, dict):
            raise ValueError(f"env_options must be a dict, got {self.env_options!r}")
        forbidden = {"n_agents", "max_cycles", "scenario"} & set(self.env_options)
        if forbidden:
            raise ValueError(f"env_options must not set {sorted(forbidden)}: use agent_counts, "
                             "steps_per_episode and scenarios")
        families = self.scenarios  # the names are checked against mapf_env's by collect
        if (isinstance(families, str) or not isinstance(families, tuple | list) or not families
                or not all(isinstance(name, str) for name in families)
                or len(set(families)) != len(families)):
            raise ValueError(f"scenarios must be a non-empty sequence of distinct scenario "
                             f"family names, got {families!r}")
        object.__setattr__(self, "scenarios", tuple(families))

    def counts_of(self, scenario: str) -> int:
        """How many N groups `scenario` gets: 1 for 'dense' (its capacity), else agent_counts."""
        return 1 if scenario == "dense" else len(self.agent_counts)

    @property
    def n_episodes(self) -> int:
        """Episodes in the whole collection (every family)."""
        return sum(self.counts_of(name) for name in self.scenarios) * self.episodes_per_count

    @property
    def n_frames(self) -> int:
        """Maps in the whole collection.

        Episodes never end early under random actions except in the rare event that all robots
        sit on their goals at once.
        """
        return self.n_episodes * self.steps_per_episode

    def describe(self) -> dict[str, dict[str, Any]]:
        """Each field's value, description and source (`mapf_common.fields.describe`)."""
        return describe(self)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, as stored in the manifest."""
        data = dataclasses.asdict(self)
        data["agent_counts"] = list(self.agent_counts)
        data["scenarios"] = list(self.scenarios)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CollectConfig:
        """Inverse of `to_dict`.

        A dict without ``scenarios`` (a manifest written before families) is the open map's;
        unknown keys raise `ValueError`.
        """
        check_known_keys(cls, data, "collect config keys")
        data = dict(data)
        data["agent_counts"] = tuple(data["agent_counts"])
        data["scenarios"] = tuple(data.get("scenarios", ("open",)))
        return cls(**data)


COLLECT_PRESETS: dict[str, CollectConfig] = {
    "thesis": CollectConfig(),
    # a few thousand maps: the demo and the tests
    "small": CollectConfig(agent_counts=(2, 4, 8, 16, 32, 64), episodes_per_count=8,
                           steps_per_episode=64, episodes_per_shard=4),
    # every family at a CPU-sized scale: 5 families x N in (2, ..., 64) (dense: its capacity,
    # 150 robots) x 4 episodes x 32 steps = 3,200 maps
    "families-cpu": CollectConfig(agent_counts=(2, 4, 8, 16, 32, 64), episodes_per_count=4,
                                  steps_per_episode=32, episodes_per_shard=4,
                                  scenarios=("open", "dense", "obstacles", "bottleneck",
                                             "rooms")),
}


@dataclass(frozen=True)
class ModelConfig:
    """The autoencoder of thesis §4.2 (Fig 4.1)."""

    map_size: int = option(64, "Side of the square RGB input map.", "thesis §3.1", 16)
    channels: tuple[int, ...] = option(
        (32, 64, 128, 256), "Output channels of the 4 stride-2 conv layers (kernel 3, padding "
        "1, LeakyReLU 0.01). For a 64x64 map they give 32x32, 16x16, 8x8, 4x4 feature maps, "
        "not the thesis' listed 50/25/13/6 (which stride-2 convolutions cannot produce).",
        "thesis §4.2")
    hidden_dim: int = option(512, "Width of the first of the 2 linear layers to h.", "ours", 1)
    latent_dim: int = option(
        64, "Size of h. The policy maps its 14-number observation to dim(h) and concatenates "
        "h (Fig 5.2), so dim(h) is also the policy width: 64 matches SB3's default MLP width, "
        "keeps CPU training fast, and compresses a 12,288-number map 192x.", "ours", 1)
    skip_connections: bool = option(
        True, "The 4 skips enc1->dec4, enc2->dec3, enc3->dec2, enc4->dec1 (concatenated); "
        "False for the ablation.", "thesis §4.2")
    negative_slope: float = option(0.01, "LeakyReLU slope.", "thesis §4.2", 0.0)

    def __post_init__(self) -> None:
        check_fields(self)
        channels = tuple(self.channels)
        if len(channels) != 4 or any(not isinstance(c, int) or c < 1 for c in channels):
            raise ValueError(f"channels must be 4 positive ints, got {self.channels!r}")
        object.__setattr__(self, "channels", channels)
        if self.map_size % 16:
            raise ValueError(f"map_size={self.map_size} must be a multiple of 16 (four "
                             "stride-2 layers)")

    def describe(self) -> dict[str, dict[str, Any]]:
        """Each field's value, description and source (`mapf_common.fields.describe`)."""
        return describe(self)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, as stored in checkpoints and encoder files."""
        data = dataclasses.asdict(self)
        data["channels"] = list(self.channels)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of `to_dict`; unknown keys raise `ValueError`."""
        check_known_keys(cls, data, "model config keys")
        data = dict(data)
        data["channels"] = tuple(data.get("channels", (32, 64, 128, 256)))
        return cls(**data)


@dataclass(frozen=True)
class TrainConfig:
    """Training of the autoencoder (thesis §4.3: MSE, Adam, ~100k steps)."""

    steps: int = option(100_000, "Optimizer steps.", "thesis §4.3 (~100k)", 1)
    batch_size: int = option(64, "Maps per step.", "ours", 1)
    learning_rate: float = option(1e-3, "Adam learning rate.", "ours", 0.0)
    eval_every: int = option(1000, "Steps between validation losses (and CSV/TB rows).",
                             "ours", 1)
    eval_batches: int = option(8, "Validation batches per evaluation.", "ours", 1)
    checkpoint_every: int = option(5000, "Steps between checkpoints.", "ours", 1)
    figure_steps: tuple[int, ...] = option(
        (1000, 10_000, 100_000), "Steps at which a grid of validation originals vs "
        "reconstructions is saved (Fig 4.2).", "thesis Fig 4.2")
    seed: int = option(0, "Seed of initialization and batch sampling.", "ours", 0)
    split_seed: int = option(0, "Seed of the episode shuffle before the 90:10 split.",
                             "ours", 0)
    val_fraction: float = option(0.1, "Fraction of episodes held out for validation.",
                                 "thesis §3.2 (90:10)", 0.0)
    device: str = option("auto", "'auto' (GPU when present), 'cpu' or 'cuda'.", "ours",
                         choices=("auto", "cpu", "cuda"))
    loss: str = option(
        "bce", "Training objective on the sigmoid output: 'bce' (binary cross-entropy) or "
        "'mse' (the thesis). Deviation: with MSE the mostly black maps drive every output "
        "logit below -20 within 50 Adam steps (lr 1e-3; 1e-4 is only slower), the sigmoid "
        "saturates, gradients vanish and training stops at the all-black image; BCE keeps a "
        "gradient. Validation is reported as MSE either way.", "ours", choices=("bce", "mse"))

    def __post_init__(self) -> None:
        check_fields(self)
        object.__setattr__(self, "figure_steps", tuple(int(s) for s in self.figure_steps))
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction={self.val_fraction} must be in (0, 1)")

    def describe(self) -> dict[str, dict[str, Any]]:
        """Each field's value, description and source (`mapf_common.fields.describe`)."""
        return describe(self)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        data = dataclasses.asdict(self)
        data["figure_steps"] = list(self.figure_steps)
        return data
