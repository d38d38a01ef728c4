"""The thesis pipeline at the ``smoke`` budget, end to end, and its resumability."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from mapf_experiment.budgets import BUDGETS, Budget, get_budget
from mapf_experiment.labels import NO_SKIP, SHUFFLED, ZEROS, ControllerId, slug
from mapf_experiment.pipeline import run_experiment

SMOKE = BUDGETS["smoke"]
REFERENCES = {"orca (privileged)", "orca (sensor-only)", "heuristic", "heuristic + filter",
              "random"}
CONTROLLERS = {"ippo", "ippo + filter", "mappo", "wm-mappo", ZEROS, SHUFFLED, NO_SKIP,
               *REFERENCES}


@pytest.fixture(scope="module")
def smoke(smoke_experiment: Path) -> Path:
    """One smoke experiment, run through the CLI (conftest.py)."""
    return smoke_experiment


def test_smoke_budget_produces_tables_figures_and_the_configuration(smoke: Path) -> None:
    results = (smoke / "results.md").read_text(encoding="utf-8")
    assert "; evaluated on N=[4, 8], 4 episodes per N" in results
    for name in ("success_vs_agents.png", "agent_success_vs_agents.png", "return_vs_agents.png"):
        png = smoke / "results" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"results/{name}" in results
    summary = json.loads((smoke / "results" / "sweep_summary.json").read_text())
    assert {(row["controller"], row["n_agents"]) for row in summary} == {
        (c, n) for c in CONTROLLERS for n in SMOKE.eval_agents}
    for row in summary:  # trained controllers: one sample per training seed
        units = (len(SMOKE.seeds) if row["controller"] not in REFERENCES
                 else SMOKE.eval_episodes)
        assert row["n_units"] == units and row["n_episodes"] == SMOKE.eval_episodes
        assert 0.0 <= row["agent_success"] <= 1.0
    returns = json.loads((smoke / "results" / "return_summary.json").read_text())
    assert {(row["controller"], row["n_agents"]) for row in returns} == {
        (a, n) for a in ("ippo", "mappo", "wm-mappo") for n in SMOKE.return_agents}
    assert "| wm-mappo (h = 0) | 4 |" in results and '"name": "smoke"' in results
    assert "1,000,000,000 + N·1,000,000 + i" in results  # the evaluation seeds are stated
    rows = (smoke / "results" / "sweep_rows.csv").read_text().splitlines()
    assert len(rows) == 1 + len(CONTROLLERS) * len(SMOKE.eval_agents) * SMOKE.eval_episodes
    assert json.loads((smoke / "budget.json").read_text()) == json.loads(
        json.dumps(SMOKE.to_dict()))
    for algo in ("ippo", "mappo", "wm-mappo", NO_SKIP):
        assert (smoke / "runs" / f"{slug(algo)}_n4_seed0" / "model.zip").is_file()


def test_results_record_the_code_that_made_them(smoke: Path, tmp_path: Path) -> None:
    from mapf_common.provenance import describe, provenance
    from mapf_experiment.readme_tables import publish, readme_section
    from mapf_experiment.report import markdown_table

    here = provenance()
    record = json.loads((smoke / "results" / "provenance.json").read_text())
    assert record["results"] == here
    runs = {entry["run"] for entry in record["runs"]}
    assert f"runs/{slug(NO_SKIP)}_n4_seed0" in runs and "return_runs/ippo_n6_seed0" in runs
    assert all(entry["provenance"] == here and entry["resumes"] == []
               for entry in record["runs"])
    results = (smoke / "results.md").read_text(encoding="utf-8")
    assert f"## Source\n\n- Results written by {describe(here)}." in results
    assert f"- Policies trained by {describe(here)}: {len(runs)} training segments." in results

    docs = tmp_path / "docs" / "smoke"  # the copy that docs/experiment/<budget> is
    publish(smoke, docs)
    copied = (docs / "results.md").read_text(encoding="utf-8")
    assert "](success_vs_agents.png)" in copied and "](results/" not in copied
    assert (docs / "success_vs_agents.png").is_file() and (docs / "budget.json").is_file()
    for name in ("sweep_summary.json", "return_summary.json"):
        assert markdown_table(json.loads((docs / name).read_text())) in copied
    section = readme_section(docs)
    assert section == readme_section(smoke)  # the docs copy or the experiment folder alike
    assert "| wm-mappo (no-skip encoder) |" in section and "N=8" in section
    assert f"Source: results written by {describe(here)}" in " ".join(section.split("\n"))


def test_rerun_skips_finished_stages(smoke: Path) -> None:
    models = sorted(smoke.glob("*runs/*/model.zip"))
    evaluations = sorted((smoke / "eval").rglob("*.json"))
    stamps = {p: p.stat().st_mtime_ns for p in [*models, *evaluations]}
    messages: list[str] = []
    run_experiment("smoke", smoke, progress=False, log=messages.append)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # nothing retrained/re-run
    timings = json.loads((smoke / "timings.json").read_text())
    assert len(timings) == 2 and sum(timings[1].values()) < sum(timings[0].values()) / 4


def test_another_budget_in_the_same_folder_is_refused(smoke: Path) -> None:
    other = dataclasses.replace(SMOKE, eval_episodes=5)
    with pytest.raises(ValueError, match=r"another budget.*eval_episodes"):
        run_experiment(other, smoke, progress=False, log=lambda _: None)


def test_a_budget_json_written_before_a_field_existed_still_resumes(tmp_path: Path) -> None:
    from mapf_experiment.pipeline import _claim_folder

    stored = SMOKE.to_dict()
    del stored["algos"], stored["preset"]  # fields added later, at their defaults
    (tmp_path / "budget.json").write_text(json.dumps(stored))
    _claim_folder(tmp_path, SMOKE)  # accepted
    with pytest.raises(ValueError, match=r"differs in \['algos'\]"):
        _claim_folder(tmp_path, dataclasses.replace(SMOKE, algos=("ippo", "mappo", "wm-mappo",
                                                                   "wm-local")))


def test_budgets_are_validated() -> None:
    assert get_budget("cpu").train_agents == 20 and get_budget("full").eval_episodes == 128
    assert get_budget("full").eval_agents == (20, 40, 60, 80, 100)
    with pytest.raises(ValueError, match=r"unknown budget 'tiny'; choose one of"):
        get_budget("tiny")
    with pytest.raises(ValueError, match="ppo_steps must be an int >= 1"):
        dataclasses.replace(SMOKE, ppo_steps=0)
    with pytest.raises(ValueError, match="seeds holds duplicates"):
        dataclasses.replace(SMOKE, seeds=(0, 0))
    with pytest.raises(ValueError, match="eval_agents must be a tuple"):
        dataclasses.replace(SMOKE, eval_agents=[4, 8])
    with pytest.raises(ValueError, match="algos must be distinct names of"):
        dataclasses.replace(SMOKE, algos=("ippo", "sac"))
    with pytest.raises(ValueError, match="ablations need 'wm-mappo'"):
        dataclasses.replace(SMOKE, algos=("ippo", "wm-local"))
    assert SMOKE.algos == ("ippo", "mappo", "wm-mappo")  # the thesis' three by default
    assert isinstance(SMOKE, Budget)


def test_budget_presets_and_mixes_are_validated() -> None:
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        dataclasses.replace(SMOKE, preset="fast")
    with pytest.raises(ValueError, match="mixed_agents must hold >= 2 robot counts"):
        dataclasses.replace(SMOKE, mixed_agents=(4,))
    with pytest.raises(ValueError, match="return_eval_episodes must be an int >= 0"):
        dataclasses.replace(SMOKE, return_eval_episodes=-1)
    large = get_budget("large-n")
    assert large.preset == "recommended" and large.return_episodes == 128
    assert large.thesis_return_agents == (20, 40) and large.mixed_agents == (10, 20, 40)


def test_scenes_and_names_of_single_and_mixed_crowds() -> None:
    from mapf_experiment.stages import run_name, scenes_for

    cpu = get_budget("cpu")  # 8 scenes of 20: 160 robots per step
    assert scenes_for(cpu, 20) == 8 and scenes_for(cpu, 40) == 4 and scenes_for(cpu, 100) == 2
    assert scenes_for(cpu, (10, 20, 40)) == 6  # two rounds of 10 + 20 + 40 = 140 robots
    mixed = ControllerId("ippo", crowd=(10, 20, 40))
    assert run_name(mixed, (10, 20, 40), 1) == "ippo_mix10-20-40_seed1"
    assert run_name(ControllerId("wm-mappo", preset="thesis"), 40, 0) == "wm-mappo_n40_seed0_thesis"
    no_skip = ControllerId("wm-mappo", encoder="noskip")
    assert run_name(no_skip, 4, 0) == "wm-mappo_no-skip_encoder_n4_seed0"  # committed runs


def test_scenes_for_is_unchanged_for_every_budget() -> None:
    """scenes_for (now sb3_ext's rule) gives its old formula's scenes: no budget changes."""
    from mapf_experiment.stages import scenes_for

    def before(budget: Budget, n_agents: int | tuple[int, ...]) -> int:  # the old body
        if isinstance(n_agents, tuple):
            rounds = max(1, round(budget.n_envs * budget.train_agents / sum(n_agents)))
            return rounds * len(n_agents)
        return max(1, round(budget.n_envs * budget.train_agents / n_agents))

    for budget in BUDGETS.values():
        crowds = [*range(1, 301), *budget.return_agents, *budget.thesis_return_agents,
                  (10, 20, 40), (2, 4), (100, 150)]
        if budget.mixed_agents:
            crowds.append(budget.mixed_agents)
        for n_agents in crowds:
            assert scenes_for(budget, n_agents) == before(budget, n_agents), (budget.name,
                                                                              n_agents)


@pytest.fixture(scope="module")
def large_smoke(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Budget]:
    """The smoke scale with large-n's structure: recommended preset, thesis extras, a mix."""
    budget = dataclasses.replace(SMOKE, name="smoke-large-n", ablations=False,
                                 preset="recommended", thesis_return_agents=(4,),
                                 mixed_agents=(2, 4), return_eval_episodes=2)
    out = tmp_path_factory.mktemp("experiment") / "large"
    run_experiment(budget, out, progress=False, log=lambda _: None)
    return out, budget


def test_large_n_structure_trains_presets_mixes_and_draws_learning_curves(
        large_smoke: tuple[Path, Budget]) -> None:
    from sb3_ext.runs import read_run

    out, _ = large_smoke
    recommended = read_run(out / "return_runs" / "ippo_n6_seed0")["config"]
    assert recommended.preset == "recommended"
    assert recommended.env_options["collision_reward"] == -0.1
    thesis = read_run(out / "return_runs" / "ippo_n4_seed0_thesis")["config"]
    assert thesis.preset == "thesis" and "collision_reward" not in thesis.env_options
    mixed = read_run(out / "runs" / "wm-mappo_mix2-4_seed0")["config"]
    assert mixed.agent_counts == (2, 4) and mixed.preset == "recommended"
    returns = json.loads((out / "results" / "return_summary.json").read_text())
    labels = {(row["controller"], row["n_agents"]) for row in returns}
    assert ("ippo (thesis preset)", 4) in labels and ("wm-mappo", 6) in labels
    assert all(row["n_episodes"] == 2 for row in returns)
    sweep = {row["controller"] for row in
             json.loads((out / "results" / "sweep_summary.json").read_text())}
    assert {"ippo (mixed 2/4)", "mappo (mixed 2/4)", "wm-mappo (mixed 2/4)"} <= sweep
    results = (out / "results.md").read_text(encoding="utf-8")
    for algo in ("ippo", "mappo", "wm-mappo"):
        for figure in (f"learning_{algo}.png", f"diagnosis_{algo}.png"):
            assert (out / "results" / figure).read_bytes().startswith(b"\x89PNG")
            assert f"(results/{figure})" in results
    assert "preset `recommended`" in results and "thesis preset" in results


def _sweep_rows(metrics: tuple[str, ...]) -> list[dict]:
    return [{"controller": controller, "n_agents": n, "episode": i,
             **{m: float((i + n) % 2) for m in metrics}}
            for controller in ("heuristic", "random") for n in (4, 8) for i in range(3)]


def test_results_show_the_collision_aware_metrics_when_the_rows_have_them(tmp_path: Path
                                                                          ) -> None:
    """Tables and figures of the collision-aware metrics; left out for rows of older code."""
    from mapf_env.metrics import METRICS
    from mapf_experiment.results import write_results
    from mapf_experiment.stats import COLLISION_METRICS

    figures = ("collision_free_success_vs_agents.png",
               "collision_free_agent_success_vs_agents.png", "collision_rate_vs_agents.png")
    new = write_results(SMOKE, tmp_path / "new", _sweep_rows(METRICS), []).read_text()
    assert "collision-free agent success" in new and "collision rate" in new
    for name in figures:
        assert f"(results/{name})" in new and (tmp_path / "new" / "results" / name).is_file()
    old_metrics = tuple(m for m in METRICS if m not in COLLISION_METRICS)
    old = write_results(SMOKE, tmp_path / "old", _sweep_rows(old_metrics), []).read_text()
    assert "collision-free" not in old and "collision rate" not in old
    assert not any((tmp_path / "old" / "results" / name).exists() for name in figures)
