"""Who a compared controller is (`ControllerId`, data) and the one place its label is made.

The experiment compares trained variants, their ablations and reference controllers. Each is
a `ControllerId`: the algorithm (or the reference's spec), the world-model encoder it reads,
how its context h is fed at evaluation (the ablation), the crowd and preset it was trained
with, and whether it runs behind the safety filter. Plans, run folders and result files are
keyed by that data; the display label (the ``controller`` column of every row, table and
figure) is derived from it here, by `ControllerId.label`, and nowhere else. The labels are
those of the committed results (``docs/experiment``), so they must not change:

==================================  ================================================
ControllerId                        label
==================================  ================================================
("ippo")                            ippo
("wm-mappo", encoder="noskip")      wm-mappo (no-skip encoder)
("wm-mappo", h_mode="zeros")        wm-mappo (h = 0)
("wm-local", h_mode="shuffled")     wm-local (shuffled context)
("wm-local", crowd=(10, 20, 40))    wm-local (mixed 10/20/40)
("ippo", preset="thesis")           ippo (thesis preset)
("ippo", filtered=True)             ippo + filter
("orca"), ("orca-sensor")           orca (privileged), orca (sensor-only)
==================================  ================================================

File names are made from labels by `slug`; `controller_order` is the row order of the
tables; `default_trained_name` is the name of a trained actor evaluated alone (``mapf-eval``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass

from mapf_experiment.batch_controller import H_MODES
from mapf_experiment.reference_controllers import FILTER_SUFFIX, PRIVILEGED_NAME, SENSOR_NAME
from sb3_ext.algos import ALGOS, uses_world_model

REFERENCE_LABELS = {"orca": PRIVILEGED_NAME, "orca-sensor": SENSOR_NAME}
"""The labels of the references whose spec is not their label (the others are their spec)."""

ENCODERS = ("skip", "noskip")
"""The world-model encoders: of the autoencoder with skip connections (the thesis'), without."""

_ABLATION_WORDS = {True: {"zeros": "h = 0", "shuffled": "shuffled h"},  # WM-MAPPO's h
                   False: {"zeros": "context = 0", "shuffled": "shuffled context"}}


@dataclass(frozen=True)
class ControllerId:
    """One compared controller, as data; `label` is its display name.

    Attributes:
        algo: the trained algorithm (`sb3_ext.algos.ALGOS`) or a reference's spec
            ("orca", "orca-sensor", "heuristic", "random").
        encoder: the world-model encoder it reads (`ENCODERS`; "noskip": the ablation
            trained on the encoder of the autoencoder without skips).
        h_mode: how its context is fed at evaluation (`H_MODES`; not "real": an ablation).
        crowd: the robot counts of the mixed crowd it was trained on (empty: one count).
        preset: the recipe it was trained with when not the budget's (a Fig 5.3 policy).
        filtered: behind the safety filter (`mapf_env.safety_filter`).
    """

    algo: str
    encoder: str = "skip"
    h_mode: str = "real"
    crowd: tuple[int, ...] = ()
    preset: str = ""
    filtered: bool = False

    def __post_init__(self) -> None:
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {list(ENCODERS)}, got {self.encoder!r}")
        if self.h_mode not in H_MODES:
            raise ValueError(f"h_mode must be one of {list(H_MODES)}, got {self.h_mode!r}")

    @property
    def label(self) -> str:
        """The display label (module table): rows' ``controller``, tables, figures."""
        label = REFERENCE_LABELS.get(self.algo, self.algo)
        if self.encoder == "noskip":
            label += " (no-skip encoder)"
        if self.crowd:
            label += f" (mixed {'/'.join(str(n) for n in self.crowd)})"
        if self.h_mode != "real":
            label += f" ({_ABLATION_WORDS[self.algo == 'wm-mappo'][self.h_mode]})"
        if self.preset:
            label += f" ({self.preset} preset)"
        return label + (FILTER_SUFFIX if self.filtered else "")

    @property
    def trained(self) -> ControllerId:
        """The policy this controller evaluates: itself without ablation and filter."""
        return dataclasses.replace(self, h_mode="real", filtered=False)

    @property
    def needs_encoder(self) -> bool:
        """Whether training it needs a frozen encoder (a world-model variant)."""
        return uses_world_model(self.algo)


NO_SKIP = ControllerId("wm-mappo", encoder="noskip").label
ZEROS = ControllerId("wm-mappo", h_mode="zeros").label
SHUFFLED = ControllerId("wm-mappo", h_mode="shuffled").label
"""The labels of the thesis' three WM-MAPPO ablations."""

CONTROLLER_ORDER = (*ALGOS, ZEROS, SHUFFLED, NO_SKIP, PRIVILEGED_NAME, SENSOR_NAME, "heuristic",
                    "random")
"""Row order of the pivot tables (controllers not listed follow, sorted)."""


def controller_order(controllers: Iterable[str]) -> list[str]:
    """`controllers` (labels) in `CONTROLLER_ORDER`; one not listed follows its variant, sorted.

    "wm-local (mixed 10/20/40)", "wm-local (context = 0)" and "ippo + filter" come after
    their variant and before the next one; a label of no listed variant goes last.
    """
    def rank(label: str) -> tuple[int, int, str]:
        if label in CONTROLLER_ORDER:
            return CONTROLLER_ORDER.index(label), 0, ""
        base = label.split(" (")[0].removesuffix(FILTER_SUFFIX)
        position = (CONTROLLER_ORDER.index(base) if base in CONTROLLER_ORDER
                    else len(CONTROLLER_ORDER))
        return position, 1, label

    return sorted(set(controllers), key=rank)


def default_trained_name(algo: str, h_mode: str = "real") -> str:
    """The name ``mapf-eval`` gives a trained actor (no ``--name``): its algo (+ "-<h_mode>").

    `mapf_experiment.controllers.controller_from_spec` without ``name=``; the experiment
    names its controllers by `ControllerId.label` instead.
    """
    return algo if h_mode == "real" else f"{algo}-{h_mode}"


def slug(label: str) -> str:
    """A file-name form of a controller label: "wm-mappo (h = 0)" → "wm-mappo_h_0"."""
    cleaned = "".join(c if c.isalnum() or c in "-_" else "_" for c in label)
    return "_".join(part for part in cleaned.split("_") if part)


def rows_name(label: str, seed: int | None) -> str:
    """The stem of a swept controller's rows file: "ippo_seed0", "heuristic" (no seed)."""
    return slug(label) + ("" if seed is None else f"_seed{seed}")
