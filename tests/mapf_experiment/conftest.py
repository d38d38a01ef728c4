"""Fixtures shared by the mapf_experiment tests."""

from __future__ import annotations

from collections.abc import Iterator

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
