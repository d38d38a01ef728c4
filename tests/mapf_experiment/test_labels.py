"""mapf_experiment.labels: who a controller is, as data, and the labels the results hold."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from mapf_experiment.budgets import family_budget, get_budget
from mapf_experiment.labels import (
    NO_SKIP,
    SHUFFLED,
    ZEROS,
    ControllerId,
    controller_order,
    rows_name,
    slug,
)
from mapf_experiment.plan import sweep_controllers, trained_controllers

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(("controller", "label"), [
    (ControllerId("ippo"), "ippo"),
    (ControllerId("wm-mappo", encoder="noskip"), "wm-mappo (no-skip encoder)"),
    (ControllerId("wm-mappo", h_mode="zeros"), "wm-mappo (h = 0)"),
    (ControllerId("wm-mappo", h_mode="shuffled"), "wm-mappo (shuffled h)"),
    (ControllerId("wm-local", h_mode="zeros"), "wm-local (context = 0)"),
    (ControllerId("wm-local", h_mode="shuffled"), "wm-local (shuffled context)"),
    (ControllerId("wm-local", crowd=(10, 20, 40)), "wm-local (mixed 10/20/40)"),
    (ControllerId("ippo", preset="thesis"), "ippo (thesis preset)"),
    (ControllerId("ippo", filtered=True), "ippo + filter"),
    (ControllerId("heuristic", filtered=True), "heuristic + filter"),
    (ControllerId("orca"), "orca (privileged)"),
    (ControllerId("orca-sensor"), "orca (sensor-only)"),
    (ControllerId("random"), "random"),
])
def test_labels_are_those_of_the_committed_results(controller: ControllerId, label: str) -> None:
    assert controller.label == label
    assert controller.trained.h_mode == "real" and not controller.trained.filtered


def test_the_thesis_ablations_and_file_names() -> None:
    assert (ZEROS, SHUFFLED, NO_SKIP) == ("wm-mappo (h = 0)", "wm-mappo (shuffled h)",
                                          "wm-mappo (no-skip encoder)")
    assert slug(ZEROS) == "wm-mappo_h_0"
    assert rows_name(NO_SKIP, 1) == "wm-mappo_no-skip_encoder_seed1"
    assert rows_name("heuristic + filter", None) == "heuristic_filter"
    assert controller_order(["random", "ippo + filter", "mine", ZEROS, "ippo"]) == [
        "ippo", "ippo + filter", ZEROS, "random", "mine"]


def test_bad_identity_is_refused_naming_the_field() -> None:
    with pytest.raises(ValueError, match=r"encoder must be one of \['skip', 'noskip'\], got 'x'"):
        ControllerId("wm-mappo", encoder="x")
    with pytest.raises(ValueError, match=r"h_mode must be one of \['real', 'zeros', 'shuffled'\]"):
        ControllerId("wm-mappo", h_mode="mean")


def test_a_controller_listed_twice_is_swept_once() -> None:
    """wm-mappo in both the thesis ablations and context_ablations: one set of rows."""
    import dataclasses

    smoke = get_budget("smoke")
    both = dataclasses.replace(smoke, context_ablations=("wm-mappo",))
    runs = {(c, s): Path(f"run{s}") for s in both.seeds for c in trained_controllers(both)}
    labels = [(s.controller.label, s.seed) for s in sweep_controllers(both, runs)]
    assert len(labels) == len(set(labels)) and (ZEROS, both.seeds[0]) in labels


@pytest.mark.parametrize("name", ["cpu", "families", "large-n"])
def test_the_plan_names_every_controller_of_the_committed_rows(name: str) -> None:
    """Every label in docs/experiment/<budget> is one the plan gives (none renamed)."""
    budget = get_budget(name)
    parts = ([(family_budget(budget, f), ROOT / "docs" / "experiment" / name / f)
              for f in budget.families] or [(budget, ROOT / "docs" / "experiment" / name)])
    for part, folder in parts:
        runs = {(c, s): Path("run") for s in part.seeds for c in trained_controllers(part)}
        planned = {swept.controller.label for swept in sweep_controllers(part, runs)}
        with open(folder / "sweep_summary.csv", newline="", encoding="utf-8") as file:
            committed = {row["controller"] for row in csv.DictReader(file)}
        assert committed <= planned, sorted(committed - planned)
