"""The training variants, named once: the ``algo`` of every run.

| algo | actor reads | critic reads |
|---|---|---|
| ``"ippo"`` | local observation | local observation |
| ``"mappo"`` | local observation | all agents' observations, own first |
| ``"wm-mappo"`` | local observation + h | local observation + h |
| ``"wm-local"`` | local observation (with its position) + f + h | the same |

The first three are the thesis'. ``"wm-local"`` is ours: the same frozen encoder,
still one call per env step on the global map, but each robot also reads f, the encoder's
spatial feature map sampled at its own position (`sb3_ext.map_to_latent`), and its own
normalized position (env option ``observe_position``).

The name selects the per-agent observation layout (`sb3_ext.observations`), the policy's
slices (`sb3_ext.observations.layout_slices`) and the run folder's ``algo`` entry; the
``mapf-train --algo`` choices and the experiment's variants are this tuple.
"""

from __future__ import annotations

ALGOS = ("ippo", "mappo", "wm-mappo", "wm-local")

THESIS_ALGOS = ("ippo", "mappo", "wm-mappo")
"""The thesis' three variants (wm-local is ours): what the existing experiment budgets train."""

WORLD_MODEL_ALGOS = ("wm-mappo", "wm-local")
"""The variants that read the frozen encoder's output (they need an encoder file)."""


def check_algo(algo: object) -> str:
    """`algo` itself if it is one of `ALGOS`; ValueError listing them otherwise."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    return algo  # type: ignore[return-value]


def uses_world_model(algo: str) -> bool:
    """Whether `algo` reads the frozen encoder (one of `WORLD_MODEL_ALGOS`)."""
    return algo in WORLD_MODEL_ALGOS
