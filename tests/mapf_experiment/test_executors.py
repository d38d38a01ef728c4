"""The executors: Ray gives the serial run's results, retries dead workers, names failures.

One local Ray (2 CPUs) is shared by the module's tests; they are skipped without Ray.
"""

from __future__ import annotations

import json
import re
import socket
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from mapf_common.folder_lock import FolderInUseError, folder_lock
from mapf_experiment.budgets import BUDGETS
from mapf_experiment.cli import experiment_main
from mapf_experiment.executors import (
    RayExecutor,
    SerialExecutor,
    Task,
    TaskFailedError,
    check_address,
)
from mapf_experiment.pipeline import run_experiment
from mapf_experiment.plan import plan_experiment
from mapf_experiment.progress import Progress
from tests.mapf_experiment import executor_tasks

SMOKE = BUDGETS["smoke"]
PROGRESS_LINE = re.compile(r"^\[smoke\] (\d+)/(\d+) done, (\d+) running, (\d+) left"
                           r"( — running: .+)?$")
NOT_COMPARED = ("timings.json", "results.md", "results/provenance.json")
"""Files that differ between two runs by design: wall times, the folder, the time of day."""


@pytest.fixture(scope="module")
def ray_session() -> Iterator[object]:
    """A local Ray with 2 CPUs for the module's tests."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def ray_smoke(ray_session: object, tmp_path_factory: pytest.TempPathFactory
              ) -> tuple[Path, list[str]]:
    """The smoke experiment run by the Ray executor (one thread per task); its progress lines."""
    out = tmp_path_factory.mktemp("ray") / "smoke"
    lines: list[str] = []
    run_experiment("smoke", out, progress=False, log=lines.append,
                   executor=RayExecutor(cpus_per_task=1))
    return out, lines


def _files(root: Path) -> set[str]:
    return {str(path.relative_to(root)) for path in root.rglob("*")
            if path.is_file() and path.parts[len(root.parts)] in ("eval", "results", "videos")}


def test_ray_gives_the_serial_results(smoke_experiment: Path,
                                      ray_smoke: tuple[Path, list[str]]) -> None:
    ray_out, _ = ray_smoke
    files = _files(smoke_experiment)
    assert files == _files(ray_out)
    assert any(name.startswith("eval/sweep/") for name in files)
    assert any(name.startswith("eval/return/") for name in files)
    assert not any("parts" in name for name in files)  # assembled, then removed
    for name in sorted(files - set(NOT_COMPARED)):
        serial, ray = smoke_experiment / name, ray_out / name
        if name.endswith(".json"):
            assert json.loads(serial.read_text()) == json.loads(ray.read_text()), name
        elif name.endswith(".csv"):
            assert serial.read_text() == ray.read_text(), name
    summary = (smoke_experiment / "results.md").read_text().replace(str(smoke_experiment), "")
    tables = summary.split("## Source")[0]  # the source and versions name this process
    assert tables == (ray_out / "results.md").read_text().replace(str(ray_out), "").split(
        "## Source")[0]


def test_ray_run_reports_progress_timings_and_one_log_per_task(
        ray_smoke: tuple[Path, list[str]]) -> None:
    out, lines = ray_smoke
    fresh = plan_experiment(SMOKE, out.parent / "fresh", False).waves
    assert [name for name, _ in fresh] == [
        "collect world-model data", "train autoencoders and encoder-free policies",
        "train world-model policies", "evaluate"]
    second, third = dict(fresh)[fresh[1][0]], dict(fresh)[fresh[2][0]]
    assert [t.name for t in second[:2]] == ["train autoencoder (skip)",
                                            "train autoencoder (noskip)"]
    assert all(("ippo" in t.name or "mappo" in t.name) and "wm-mappo" not in t.name
               for t in second[2:])
    assert all("wm-mappo" in t.name for t in third)
    assert len(second) + len(third) == 2 + 3 + 1 + 3 + 3  # AEs, N=20 (+ no-skip), Fig 5.3
    progress = [PROGRESS_LINE.match(line) for line in lines if not line.endswith(" s")
                and not line.endswith("...")]
    assert all(progress), lines
    assert {int(match[2]) for match in progress} == {sum(len(tasks) for _, tasks in fresh)}
    assert max(int(match[3]) for match in progress) == 2  # two CPUs, one per task
    assert progress[-1][1] == progress[-1][2] and progress[-1][3] == progress[-1][4] == "0"
    assert "— running: collect world-model data" in lines[0]
    timings = json.loads((out / "timings.json").read_text())[-1]
    assert {"wave 1: collect world-model data", "wave 4: evaluate", "whole run",
            "train ippo N=4 seed 0", "evaluate ippo seed 0 N=8"} <= set(timings)
    assert timings["whole run"] >= timings["wave 3: train world-model policies"] > 0
    logs = sorted(path.name for path in (out / "logs").iterdir())
    assert "train_ippo_N_4_seed_0.log" in logs and "evaluate_random_N_8.log" in logs
    assert "evaluate" not in dict(plan_experiment(SMOKE, out, False).waves)  # all in files
    log = (out / "logs" / "train_ippo_N_4_seed_0.log").read_text()
    assert log.startswith("=== ") and "1 threads ===" in log and "=== done in" in log


def test_one_n_gives_the_rows_of_a_many_n_sweep(smoke_experiment: Path) -> None:
    from mapf_experiment.controllers import controller_from_spec
    from mapf_experiment.sweep import evaluate_sweep

    run = str(smoke_experiment / "runs" / "wm-mappo_n4_seed0")
    for h_mode in ("real", "shuffled"):
        controller = controller_from_spec(run, h_mode=h_mode)
        both = evaluate_sweep(controller, (4, 8), 4, batch_scenes=2)
        alone = [row for n in (4, 8) for row in evaluate_sweep(controller, (n,), 4,
                                                               batch_scenes=2)]
        assert both == alone, h_mode


def test_a_killed_worker_is_retried_and_gets_the_lock_of_the_dead_attempt(
        ray_session: object, tmp_path: Path) -> None:
    log = tmp_path / "logs" / "die.log"
    task = Task("die once", executor_tasks.die_once, (tmp_path / "marker", tmp_path / "run"),
                log)
    lines: list[str] = []
    results = RayExecutor(retries=1).run([task], Progress("test", 1, lines.append))
    assert [value for value, _ in results] == ["retried"]
    assert (tmp_path / "marker").exists() and log.read_text().count(" threads ===") == 2
    assert lines == ["[test] 0/1 done, 1 running, 0 left — running: die once",
                     "[test] 1/1 done, 0 running, 0 left"]


def test_a_task_failing_every_attempt_is_named(ray_session: object, tmp_path: Path) -> None:
    log = tmp_path / "fail.log"
    tasks = [Task("always fails", executor_tasks.fail, ("boom",), log)]
    with pytest.raises(TaskFailedError, match=r"task 'always fails' failed after 2 "
                                              r"attempt\(s\): ValueError: boom; its output "
                                              r"is in .*fail\.log"):
        RayExecutor(retries=1).run(tasks, Progress("test", 1, lambda _: None))
    assert log.read_text().count("ValueError: boom") == 2  # both attempts' tracebacks
    with pytest.raises(ValueError, match=r"^boom$"):  # serial: the error itself, no retry
        SerialExecutor().run(tasks, Progress("test", 1, lambda _: None))


def test_serial_tasks_write_their_logs_on_their_threads(tmp_path: Path,
                                                        capfd: pytest.CaptureFixture[str]
                                                        ) -> None:
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        log = tmp_path / "logs" / "talk.log"
        task = Task("talk", executor_tasks.talk_and_count_threads, ("hello",), log)
        lines: list[str] = []
        [(counted, _)] = SerialExecutor(cpus_per_task=1).run([task],
                                                             Progress("t", 1, lines.append))
        assert counted == 1 and torch.get_num_threads() == 2  # set for the task only
        [(default, _)] = SerialExecutor().run([task], Progress("t", 1, lambda _: None))
        assert default == 1  # by default one thread, as on Ray (issue 22, item 5)
        [(as_is, _)] = SerialExecutor(None).run([task], Progress("t", 1, lambda _: None))
        assert as_is == 2  # None: torch's threads as they are
    finally:
        torch.set_num_threads(threads)
    text = log.read_text()
    for where in ("python stdout", "python stderr", "fd 1", "fd 2"):
        assert text.count(f"{where}: hello") == 3, text
    assert "hello" not in "".join(capfd.readouterr())
    assert lines == ["[t] 0/1 done, 1 running, 0 left — running: talk",
                     "[t] 1/1 done, 0 running, 0 left"]


def test_progress_line_lists_what_runs() -> None:
    lines: list[str] = []
    progress = Progress("cpu", 40, lines.append)
    progress.done = 12
    progress.started([f"train ippo N=20 seed {s}" for s in range(6)])
    progress.finished("train ippo N=20 seed 0")
    assert lines[-1] == ("[cpu] 13/40 done, 5 running, 22 left — running: train ippo N=20 seed "
                         "1, train ippo N=20 seed 2, train ippo N=20 seed 3, train ippo N=20 "
                         "seed 4 ... and 1 more")


@pytest.mark.parametrize("executor", ["serial", "ray"])
def test_a_second_driver_on_a_folder_is_refused(executor: str, ray_session: object,
                                                tmp_path: Path) -> None:
    out = tmp_path / "busy"
    errors: list[BaseException] = []

    def second_driver() -> None:
        try:
            run_experiment("smoke", out, progress=False, log=lambda _: None,
                           executor=SerialExecutor() if executor == "serial"
                           else RayExecutor())
        except BaseException as error:  # handed to the test thread
            errors.append(error)

    with folder_lock(out):  # the first driver: this thread
        thread = threading.Thread(target=second_driver)
        thread.start()
        thread.join(60)
    assert len(errors) == 1 and isinstance(errors[0], FolderInUseError), errors
    assert not out.exists()  # nothing written; the lock's folder went with it


def _one_error_line(err: str) -> str:
    assert err.count("\n") == 1 and err.startswith("mapf-experiment: error: "), err
    return err.removeprefix("mapf-experiment: error: ").rstrip("\n")


def _closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.parametrize(("extra", "message"), [
    (["--ray-address", "auto"], "--ray-address needs --executor ray"),
    (["--retries", "3"], "--retries needs --executor ray"),
    (["--executor", "ray", "--ray-address", "nowhere"],
     "--ray-address must be host:port, ray://host:port or auto, got 'nowhere'"),
    (["--executor", "ray", "--cpus-per-task", "0"], "--cpus-per-task must be a number >= 1"),
    (["--executor", "ray", "--ray-address", "127.0.0.1:{port}"],
     "--ray-address 127.0.0.1:{port}: nothing answers at 127.0.0.1:{port}"),
    (["--executor", "ray", "--ray-address", "ray://127.0.0.1:{port}"],
     "--ray-address ray://127.0.0.1:{port}: nothing answers at 127.0.0.1:{port}"),
])
def test_bad_executor_options_are_one_line_before_any_work(
        extra: list[str], message: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ray")
    port = str(_closed_port())
    out = tmp_path / "out"
    start = time.monotonic()
    argv = ["--budget", "smoke", "--out", str(out), *[a.replace("{port}", port) for a in extra]]
    assert experiment_main(argv) == 2
    assert time.monotonic() - start < 30
    assert _one_error_line(capsys.readouterr().err).startswith(message.replace("{port}", port))
    assert not out.exists()


def test_ray_executor_without_ray_names_the_extra(monkeypatch: pytest.MonkeyPatch,
                                                  tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)
    out = tmp_path / "out"
    assert experiment_main(["--budget", "smoke", "--out", str(out), "--executor", "ray"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert (line.startswith("No module named 'ray': this command needs the ")
            and '"distributed"' in line
            and 'pip install "mapf-env[world-model,rl,distributed]"' in line)
    assert not out.exists()


def test_address_forms() -> None:
    assert check_address("auto") is None
    assert check_address("10.0.0.1:6379") == ("10.0.0.1", 6379)
    assert check_address("ray://head:10001") == ("head", 10001)
    with pytest.raises(ValueError, match="--ray-address must be"):
        check_address("ray://head")


def test_a_planted_results_symlink_is_refused_on_resume(smoke_experiment: Path,
                                                        tmp_path: Path) -> None:
    """A copy of a finished experiment holding ``results.md -> <victim>`` (issue 22, item 2)."""
    import shutil

    from mapf_common.files import UnsafeTargetError

    copy = tmp_path / "copy"
    shutil.copytree(smoke_experiment, copy, symlinks=True)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (copy / "results.md").unlink()
    (copy / "results.md").symlink_to(victim)
    with pytest.raises(UnsafeTargetError, match=f"{copy / 'results.md'} is a symlink to "
                                                f"{victim}, outside the output folder {copy}"):
        run_experiment("smoke", copy, progress=False, log=lambda _: None,
                       executor=SerialExecutor(1))
    assert victim.read_text() == "precious" and (copy / "results.md").is_symlink()


def test_ray_workers_obey_the_drivers_symlink_rule(ray_session: object, tmp_path: Path) -> None:
    """A task's log in a planted ``logs -> <elsewhere>`` is refused in the Ray worker too."""
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    (out).mkdir()
    elsewhere.mkdir()
    (out / "logs").symlink_to(elsewhere)
    with pytest.raises(TaskFailedError, match=f"{out / 'logs'} is a symlink to {elsewhere}, "
                                              "outside the output folder"):
        run_experiment("smoke", out, progress=False, log=lambda _: None,
                       executor=RayExecutor(cpus_per_task=1, retries=0))
    assert list(elsewhere.iterdir()) == []


def test_serial_and_ray_at_their_defaults_give_the_same_results(
        ray_smoke: tuple[Path, list[str]], tmp_path: Path) -> None:
    """Issue 22, item 5: serial used torch's default threads, Ray one per task."""
    from mapf_experiment.reproducibility import differences

    ray_out, _ = ray_smoke
    out = tmp_path / "serial"
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # as a fresh driver has on a machine with 2 or more cores
    try:
        assert experiment_main(["--budget", "smoke", "--out", str(out), "--no-progress"]) == 0
    finally:
        torch.set_num_threads(threads)
    path_dependent = re.compile(r"^differs: (world_model/encoder_\w+\.pt|\S*wm-mappo\S*/"
                                r"config\.json|\S*wm-mappo\S*/model\.zip \(mapf_run\.json\))$")
    assert [d for d in differences(ray_out, out) if not path_dependent.match(d)] == []
