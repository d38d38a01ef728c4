"""Budgets with scenario families: one shared world model, each family swept to its capacity."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

import mapf_env
from mapf_experiment.budgets import BUDGETS, family_budget, family_capacity
from mapf_experiment.family_report import context_effects, seed_means, verdict
from mapf_experiment.intervals import difference_interval
from mapf_experiment.pipeline import run_experiment
from mapf_experiment.plan import plan_experiment

SMOKE = BUDGETS["families-smoke"]


def test_family_budgets_sweep_to_each_familys_capacity() -> None:
    budget = BUDGETS["families"]
    for family in budget.families:
        capacity = mapf_env.max_agents(mapf_env.NavigationConfig.from_options(scenario=family))
        part = family_budget(budget, family)
        assert family_capacity(budget, family) == capacity
        assert part.eval_agents == (20, 60, capacity) and part.families == ()
        assert part.env_options == {"scenario": family} and part.name == f"families/{family}"
        assert part.seeds == (0, 1, 2) and part.eval_episodes == 128
    assert family_budget(SMOKE, "bottleneck").eval_agents == (4, 141)
    assert family_budget(dataclasses.replace(SMOKE, eval_agents=(4, 150, 200)),
                         "open").eval_agents == (4, 150)  # N above the capacity dropped


def test_family_budgets_are_validated() -> None:
    with pytest.raises(ValueError, match=r"families must be distinct scenario families from "
                                         r"\['bottleneck', 'dense', 'obstacles', 'open'"):
        dataclasses.replace(SMOKE, families=("open", "maze"))
    with pytest.raises(ValueError, match="families must be distinct"):
        dataclasses.replace(SMOKE, families=("open", "open"))
    with pytest.raises(ValueError, match="env_options must not set 'scenario'"):
        dataclasses.replace(SMOKE, env_options={"scenario": "rooms"})
    with pytest.raises(ValueError, match=r"family 'obstacles' holds 100 robots, fewer than the "
                                         r"120 trained on"):
        dataclasses.replace(SMOKE, families=("obstacles",), train_agents=120)
    with pytest.raises(ValueError, match="mixed_algos must be distinct names of algos"):
        dataclasses.replace(SMOKE, mixed_algos=("mappo",))
    with pytest.raises(ValueError, match="and needs mixed_agents"):
        dataclasses.replace(SMOKE, mixed_agents=())
    with pytest.raises(ValueError, match=r"context_ablations must be distinct world-model "
                                         r"variants of algos \['wm-local'\]"):
        dataclasses.replace(SMOKE, context_ablations=("ippo",))


def test_mixed_algos_pick_the_variants_trained_on_mixed_crowds() -> None:
    assert SMOKE.trained_mixed == ("wm-local",)
    assert dataclasses.replace(SMOKE, mixed_algos=()).trained_mixed == SMOKE.algos
    assert dataclasses.replace(SMOKE, mixed_algos=(), mixed_agents=()).trained_mixed == ()


@pytest.fixture(scope="module")
def families(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The families-smoke experiment: open and bottleneck on one world model."""
    out = tmp_path_factory.mktemp("experiment") / "families"
    run_experiment(SMOKE, out, progress=False, log=lambda _: None)
    return out


def test_one_world_model_serves_every_family(families: Path) -> None:
    from sb3_ext.runs import read_run

    manifest = json.loads((families / "world_model" / "data" / "manifest.json").read_text())
    assert set(manifest["config"]["scenarios"]) == {"open", "bottleneck"}
    encoder = (families / "world_model" / "encoder_skip.pt").resolve()
    for family in SMOKE.families:
        assert not (families / family / "world_model").exists()
        local = read_run(families / family / "runs" / "wm-local_n4_seed1")["config"]
        assert local.env_options == {"scenario": family, "observe_position": True}
        assert Path(local.encoder_path) == encoder
        ippo = read_run(families / family / "runs" / "ippo_n4_seed0")["config"]
        assert ippo.env_options == {"scenario": family}
        mixed = read_run(families / family / "runs" / "wm-local_mix2-4_seed0")["config"]
        assert mixed.agent_counts == (2, 4)
        assert not (families / family / "runs" / "ippo_mix2-4_seed0").exists()


def test_each_family_is_swept_to_its_capacity_with_mixes_and_context_ablations(
        families: Path) -> None:
    expected = {"ippo", "ippo + filter", "wm-local", "wm-local (mixed 2/4)",
                "wm-local (context = 0)", "wm-local (shuffled context)", "orca (privileged)",
                "orca (sensor-only)", "heuristic", "heuristic + filter", "random"}
    heuristic = {}
    for family, capacity in (("open", 150), ("bottleneck", 141)):
        summary = json.loads((families / family / "results" / "sweep_summary.json").read_text())
        assert {s["controller"] for s in summary} == expected
        assert {s["n_agents"] for s in summary} == {4, capacity}
        heuristic[family] = json.loads((families / family / "eval" / "sweep" /
                                        "heuristic.json").read_text())
        text = (families / family / "results.md").read_text(encoding="utf-8")
        assert f"budget `families-smoke/{family}`" in text
        assert (f"`mapf-experiment --budget families-smoke --out {families}` (scenario family "
                f"`{family}`, in {family}/)") in text
    # the same episode seeds, another world: the wall in the way
    assert heuristic["open"][0]["agent_success"] == 1.0
    assert heuristic["bottleneck"][0]["agent_success"] < 1.0
    results = (families / "results.md").read_text(encoding="utf-8")
    for family in SMOKE.families:
        assert f"## {family} (N = " in results and f"({family}/results.md)" in results
        assert (families / "results" / f"context_{family}.png").read_bytes().startswith(
            b"\x89PNG")
    effects = json.loads((families / "results" / "context_effects.json").read_text())
    assert {(e["family"], e["controller"]) for e in effects} >= {
        ("open", "wm-local − ippo"), ("bottleneck", "wm-local − wm-local (context = 0)")}
    assert all(e["n_seeds"] == 2 for e in effects)


def test_a_finished_family_experiment_has_nothing_left_to_run(families: Path) -> None:
    waves = dict(plan_experiment(SMOKE, families, False).waves)
    assert "evaluate" not in waves  # every controller's rows are in their files
    results = families / "results.md"
    before = results.read_text(encoding="utf-8")
    run_experiment(SMOKE, families, progress=False, log=lambda _: None)
    assert results.read_text(encoding="utf-8") == before


def _rows(controller: str, seed_values: dict[int, list[float]], n: int = 20) -> list[dict]:
    return [{"controller": controller, "n_agents": n, "train_seed": seed,
             "agent_success_collision_free": value, "agent_success": value,
             "collision_rate": 1 - value}
            for seed, values in seed_values.items() for value in values]


def test_context_effects_are_welch_intervals_of_the_seeds_means() -> None:
    rows = (_rows("wm-local", {0: [0.6, 0.8], 1: [0.5, 0.5], 2: [0.9, 0.7]})
            + _rows("ippo", {0: [0.2, 0.2], 1: [0.3, 0.5], 2: [0.1, 0.3]})
            + _rows("heuristic", {None: [1.0]}))  # no training seed: not compared
    means = seed_means(rows, "agent_success")
    assert means["wm-local", 20] == pytest.approx([0.7, 0.5, 0.8])
    assert ("heuristic", 20) not in means
    (effect,) = context_effects(rows, "open")
    expected = difference_interval([0.7, 0.5, 0.8], [0.2, 0.4, 0.2])
    assert effect["controller"] == "wm-local − ippo" and effect["family"] == "open"
    assert effect["agent_success"] == pytest.approx(expected.mean)
    assert effect["agent_success_low"] == pytest.approx(expected.low)
    assert effect["collision_rate"] == pytest.approx(-expected.mean)
    assert effect["n_seeds"] == 3 and verdict(effect) == "better"
    assert verdict(effect, "collision_rate") == "better"  # fewer collisions
    assert verdict({**effect, "agent_success_collision_free_low": -0.1}) == "no effect shown"
    assert verdict({**effect, "agent_success_collision_free_low": -0.3,
                    "agent_success_collision_free_high": -0.1}) == "worse"


def test_comparisons_follow_the_controllers_present() -> None:
    from mapf_experiment.family_report import comparisons

    present = {"ippo", "mappo", "wm-local", "wm-local (context = 0)", "heuristic",
               "ippo (mixed 10/20/40)", "wm-local (mixed 10/20/40)", "wm-mappo (mixed 2/4)"}
    assert comparisons(present) == [
        ("wm-local", "ippo"), ("wm-local (mixed 10/20/40)", "ippo (mixed 10/20/40)"),
        ("wm-local", "wm-local (context = 0)")]


def test_a_snapshot_resumes_elsewhere_without_redoing_finished_work(
        families: Path, tmp_path: Path) -> None:
    """The snapshot's slim runs count as trained; a re-evaluation uses the copy's encoder."""
    import zipfile

    from mapf_experiment.snapshot import snapshot
    from sb3_ext.loading import load_actor
    from sb3_ext.model_files import OPTIMIZER_ENTRY

    copy = tmp_path / "copy"
    written = snapshot(families, copy)
    run = Path("open") / "runs" / "wm-local_n4_seed0"
    assert copy / run / "model.zip" in written and (copy / "world_model" /
                                                    "encoder_skip.pt").is_file()
    assert not (copy / "world_model" / "data").exists() and not (copy / run / "checkpoints"
                                                                  ).exists()
    with (zipfile.ZipFile(copy / run / "model.zip") as slim,
          zipfile.ZipFile(families / run / "model.zip") as full):
        assert set(slim.namelist()) == set(full.namelist()) - {OPTIMIZER_ENTRY}
    assert snapshot(families, copy) == []  # nothing changed: nothing rewritten
    stale = copy / "open" / "eval" / "sweep" / "parts" / "ippo_seed0_n4.json"
    stale.parent.mkdir(parents=True)
    stale.write_text("[]")  # a part the experiment has assembled since
    snapshot(families, copy)
    assert not stale.exists()
    load_actor(copy / run, encoder_path=copy / "world_model" / "encoder_skip.pt")

    trained = {path: path.stat().st_mtime_ns for path in copy.glob("*/runs/*/model.zip")}
    redo = copy / "open" / "eval" / "sweep" / "wm-local_seed0.json"
    redo.unlink()  # one world-model controller evaluated again, in the copy
    original_encoder = families / "world_model" / "encoder_skip.pt"
    hidden = original_encoder.rename(original_encoder.with_suffix(".hidden"))
    try:
        run_experiment(SMOKE, copy, progress=False, log=lambda _: None)
    finally:
        hidden.rename(original_encoder)
    assert {path: path.stat().st_mtime_ns for path in trained} == trained  # none retrained
    assert json.loads(redo.read_text()) == json.loads(
        (families / "open" / "eval" / "sweep" / "wm-local_seed0.json").read_text())
    for family in SMOKE.families:
        summary = families / family / "results" / "sweep_summary.json"
        assert json.loads((copy / summary.relative_to(families)).read_text()) == json.loads(
            summary.read_text())


def test_snapshot_refuses_what_is_not_an_experiment(tmp_path: Path, families: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    from mapf_experiment.snapshot import main, snapshot

    assert main([str(tmp_path), str(tmp_path / "copy")]) == 2
    assert "snapshot: error:" in capsys.readouterr().err and not (tmp_path / "copy").exists()

    with pytest.raises(ValueError, match="not an experiment folder"):
        snapshot(tmp_path, tmp_path / "copy")
    with pytest.raises(ValueError, match="must lie outside the experiment folder"):
        snapshot(families, families / "copy")


def test_the_wm_local_ablation_example_trains_each_variant(families: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture
                                                            ) -> None:
    import importlib.util

    path = Path(__file__).parents[2] / "examples" / "wm_local_ablation.py"
    spec = importlib.util.spec_from_file_location("wm_local_ablation", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    rows = example.main(["--encoder", str(families / "world_model" / "encoder_skip.pt"),
                         "--steps", "2048", "--agents", "4", "--out", str(tmp_path),
                         "--variants", "ippo + position", "wm-local",
                         "wm-local (f projected to 8)"])
    assert [row["variant"] for row in rows] == ["ippo + position", "wm-local",
                                                "wm-local (f projected to 8)"]
    assert "| ippo + position |" in capsys.readouterr().out
    from sb3_ext.runs import read_run

    config = read_run(tmp_path / "ippo_+_position")["config"]
    assert config.env_options["observe_position"] is True and config.algo == "ippo"
    projected = read_run(tmp_path / "wm-local_f_projected_to_8")["config"]
    assert (projected.algo, projected.f_projection, projected.h_projection) == (
        "wm-local", 8, None)
