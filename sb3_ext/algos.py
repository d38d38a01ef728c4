"""The three training variants of the thesis, named once: the ``algo`` of every run.

| algo | actor reads | critic reads |
|---|---|---|
| ``"ippo"`` | local observation | local observation |
| ``"mappo"`` | local observation | all agents' observations, own first |
| ``"wm-mappo"`` | local observation + h | local observation + h |

The name selects the per-agent observation layout (`sb3_ext.observations`), the policy's
slices (`sb3_ext.observations.layout_slices`) and the run folder's ``algo`` entry; the
``mapf-train --algo`` choices and the experiment's variants are this tuple.
"""

from __future__ import annotations

ALGOS = ("ippo", "mappo", "wm-mappo")


def check_algo(algo: object) -> str:
    """`algo` itself if it is one of `ALGOS`; ValueError listing them otherwise."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    return algo  # type: ignore[return-value]
