"""Fixtures shared by the mapf_experiment tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread() -> Iterator[None]:
    """Run the tests here on one torch thread.

    The networks here are tiny: one thread is fastest, and OpenMP's spinning threads cost
    up to 100x when the machine's cores are busy with other work.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def smoke_experiment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One smoke experiment, run through the CLI with the serial executor on one thread.

    Shared by the pipeline tests and the executor tests (which compare a Ray run with it).
    One thread per task, explicitly: the module-scoped one_torch_thread is not yet active
    when a session fixture is made, and results depend on torch's thread count.
    """
    from mapf_experiment.cli import experiment_main

    out = tmp_path_factory.mktemp("experiment") / "smoke"
    assert experiment_main(["--budget", "smoke", "--out", str(out), "--no-progress",
                            "--cpus-per-task", "1"]) == 0
    return out
