"""Who runs the pipeline's tasks: this process, one after another, or a Ray cluster.

`mapf_experiment.pipeline` cuts an experiment into waves of independent `Task` s (a picklable
top-level function, its arguments, a name and a log file) and hands each wave to an executor:

- `SerialExecutor` (the default) runs them here, in order. No Ray import.
- `RayExecutor` runs each as a Ray task with declared resources (``num_cpus``, ``num_gpus``)
  on a local Ray (this machine's cores) or an existing cluster (``address``).

Either way a task runs through `run_task`: its stdout and stderr (progress bars, SB3 tables,
a traceback) are appended to its own log file, torch and OpenMP/MKL get ``threads`` threads
(so that concurrent tasks do not oversubscribe the cores; None leaves torch's default), and
its wall time is measured.

A local Ray (no ``address``) is watched by `mapf_experiment.ray_reaper`: if the driver is
killed, the Ray processes it started (agents included, which would otherwise outlive it) are
ended too.

**Failures.** Ray retries a task whose worker died (``kill -9``, out of memory) or that raised,
up to ``retries`` times. The pipeline's tasks are resumable (finished files are never redone;
an autoencoder continues from its last checkpoint, a policy trains again from its start so
that its results do not depend on the interruption), so a retry loses at most one policy's
training. A killed attempt's folder locks (`mapf_common.folder_lock`) go with its process:
the kernel releases a flock when the holder dies. A task that still fails raises
`TaskFailedError` naming it and its log file, after the wave's other tasks are cancelled. The
serial executor does not retry: an error propagates as it is, as before.

**Results are identical across executors** when both give each task the same thread count,
as both do by default (``cpus_per_task=1``): every task seeds itself, and torch's results
depend on its thread count.
"""

from __future__ import annotations

import contextlib
import io
import os
import socket
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from mapf_common.command_line import UserFacingError
from mapf_common.files import Root, confine_writes, confinement_roots, open_append
from mapf_experiment.controllers import torch_threads
from mapf_experiment.progress import Progress

THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
"""Environment variables that size the math libraries' thread pools."""

CONNECT_TIMEOUT_S = 5.0
"""How long `check_reachable` waits for a cluster's port to answer."""

PROBE_TIMEOUT_S = 25.0
"""How long `probe_cluster` lets a trial ``ray.init`` take (it would wait minutes); with
`CONNECT_TIMEOUT_S` an unreachable address is an error within 30 s."""

_PROBE = "import sys, ray\nray.init(address=sys.argv[1], log_to_driver=False)\nray.shutdown()\n"


@dataclass(frozen=True)
class Task:
    """One unit of work of a wave.

    Attributes:
        name: what the progress line and timings.json call it ("train ippo N=20 seed 0").
        function: a top-level (importable, hence picklable) function.
        args: its positional arguments (picklable).
        log_file: where its stdout and stderr are appended.
        kwargs: its keyword arguments (picklable).
    """

    name: str
    function: Callable[..., Any]
    args: tuple[Any, ...]
    log_file: Path
    kwargs: dict[str, Any] = field(default_factory=dict)


class TaskFailedError(UserFacingError, RuntimeError):
    """A task failed on every attempt (`RayExecutor`); the CLIs print its message as one line."""


class Executor(Protocol):
    """Runs a wave of independent tasks; see the module docs."""

    parallel: bool
    """Whether tasks may run at the same time (the pipeline then also times each wave)."""

    def connect(self) -> None:
        """Get ready to run tasks (a cluster connection); an error before any work."""

    def run(self, tasks: Sequence[Task], progress: Progress) -> list[tuple[Any, float]]:
        """Run `tasks`; (return value, wall seconds) of each, in the order of `tasks`."""


def run_task(function: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any],
             log_file: Path, threads: int | None, roots: Sequence[Root] = ()
             ) -> tuple[Any, float]:
    """Run ``function(*args, **kwargs)`` with its output in `log_file` on `threads` threads.

    Returns (its return value, wall seconds). The thread settings and the output streams are
    restored afterwards (this may be the driver process: `SerialExecutor`). An exception is
    written to the log, then propagates. `roots` are the driver's output folders
    (`mapf_common.files.confinement_roots`): the task's writes there, its log included, obey
    the same symlink rule as the driver's, also in a Ray worker.
    """
    with confine_writes(*roots), _output_to(Path(log_file)) as stream, _threads(threads):
        print(f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} pid {os.getpid()} on "
              f"{socket.gethostname()}, {threads or 'default'} threads ===", file=stream,
              flush=True)
        start = time.perf_counter()
        try:
            value = function(*args, **kwargs)
        except BaseException:
            traceback.print_exc(file=stream)
            raise
        seconds = time.perf_counter() - start
        print(f"=== done in {seconds:.1f} s ===", file=stream, flush=True)
    return value, seconds


@contextlib.contextmanager
def _output_to(log_file: Path) -> Iterator[Any]:
    """Send stdout and stderr, Python's and the file descriptors' (C code), to `log_file`."""
    with io.TextIOWrapper(open_append(log_file), encoding="utf-8") as stream:
        for handle in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                handle.flush()
        saved = [os.dup(1), os.dup(2)]
        os.dup2(stream.fileno(), 1)
        os.dup2(stream.fileno(), 2)
        try:
            with contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
                yield stream
        finally:
            stream.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for descriptor in saved:
                os.close(descriptor)


@contextlib.contextmanager
def _threads(threads: int | None) -> Iterator[None]:
    """Run the body with torch and the math libraries on `threads` threads (None: as is)."""
    if threads is None:
        yield
        return
    before_env = {name: os.environ.get(name) for name in THREAD_VARIABLES}
    os.environ.update({name: str(threads) for name in THREAD_VARIABLES})
    try:
        with torch_threads(threads):
            yield
    finally:
        for name, value in before_env.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _check_positive(name: str, value: Any, minimum: float = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or value < minimum:
        raise ValueError(f"{name} must be a number >= {minimum}, got {value!r}")


class SerialExecutor:
    """Runs the tasks in this process, one after another (today's behaviour).

    Args:
        cpus_per_task: torch threads of each task; 1 by default, as `RayExecutor`'s, so that
            both executors give the same results at their defaults (torch rounds differently
            on another thread count); None leaves torch's threads as they are.
    """

    parallel = False

    def __init__(self, cpus_per_task: int | None = 1) -> None:
        if cpus_per_task is not None:
            _check_positive("--cpus-per-task", cpus_per_task)
        self.cpus_per_task = cpus_per_task

    def connect(self) -> None:
        """Nothing to connect to."""

    def run(self, tasks: Sequence[Task], progress: Progress) -> list[tuple[Any, float]]:
        """Run `tasks` in order; see `Executor.run`."""
        results = []
        for task in tasks:
            progress.started([task.name])
            results.append(run_task(task.function, task.args, task.kwargs, task.log_file,
                                    self.cpus_per_task))
            progress.finished(task.name)
        return results


class RayExecutor:
    """Runs each task of a wave as a Ray task, all of them at once as resources allow.

    Args:
        address: an existing cluster ("host:port", "ray://host:port" or "auto"); None starts
            a local Ray with this machine's cores (unless Ray is already initialized here, as
            in the tests: then that one is used).
        cpus_per_task: ``num_cpus`` of each task and its torch/OpenMP threads.
        gpus_per_task: ``num_gpus`` of each task (0: none; 1 where every node has a GPU).
        retries: attempts after the first, for a dead worker or an exception.
    """

    parallel = True

    def __init__(self, address: str | None = None, cpus_per_task: int = 1,
                 gpus_per_task: float = 0, retries: int = 2) -> None:
        _check_positive("--cpus-per-task", cpus_per_task)
        _check_positive("--gpus-per-task", gpus_per_task, minimum=0)
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise ValueError(f"--retries must be an int >= 0, got {retries!r}")
        if address is not None:
            check_address(address)
        self.address, self.cpus_per_task = address, cpus_per_task
        self.gpus_per_task, self.retries = gpus_per_task, retries
        self._remote: Any = None
        self._reaper: Any = None
        self.slots = 1

    def connect(self) -> None:
        """Start or join Ray (once); ValueError naming --ray-address when it cannot be reached.

        Raises ModuleNotFoundError (naming the missing "ray") when Ray is not installed.
        """
        if self._remote is not None:
            return
        import ray

        if self.address is not None:
            check_reachable(self.address)
        if not ray.is_initialized():
            runtime_env = {"env_vars": {name: str(self.cpus_per_task)
                                        for name in THREAD_VARIABLES}}
            if self.address is None:
                from mapf_experiment.ray_reaper import start_reaper

                self._reaper = start_reaper()  # ends this Ray's processes if we are killed
                ray.init(log_to_driver=False, include_dashboard=False, runtime_env=runtime_env)
            else:
                probe_cluster(self.address)
                ray.init(address=self.address, log_to_driver=False, runtime_env=runtime_env)
        cpus = ray.cluster_resources().get("CPU", 1)
        self.slots = max(1, int(cpus // self.cpus_per_task))
        self._remote = ray.remote(run_task)

    def run(self, tasks: Sequence[Task], progress: Progress) -> list[tuple[Any, float]]:
        """Submit every task of the wave and wait for all; see `Executor.run`.

        Ray does not say when a queued task starts; the progress line counts the first
        tasks in submission order, as many as the cluster has slots, as running.
        """
        import ray

        self.connect()
        roots = confinement_roots()  # the driver's output folders, for the symlink rule
        refs = [self._remote.options(
            name=task.name, num_cpus=self.cpus_per_task, num_gpus=self.gpus_per_task,
            max_retries=self.retries, retry_exceptions=True,
        ).remote(task.function, task.args, task.kwargs, task.log_file, self.cpus_per_task,
                 roots)
            for task in tasks]
        index = {ref: k for k, ref in enumerate(refs)}
        queued = list(range(len(tasks)))
        shown: list[int] = []

        def admit() -> list[str]:
            names = []
            while queued and len(shown) < self.slots:
                shown.append(queued.pop(0))
                names.append(tasks[shown[-1]].name)
            return names

        progress.started(admit())
        results: list[Any] = [None] * len(tasks)
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            k = index[ready[0]]
            try:
                results[k] = ray.get(ready[0])
            except ray.exceptions.RayError as error:
                for ref in pending:
                    ray.cancel(ref)
                raise TaskFailedError(
                    f"task {tasks[k].name!r} failed after {self.retries + 1} attempt(s): "
                    f"{_cause(error)}; its output is in {tasks[k].log_file}") from error
            if k in shown:
                shown.remove(k)
            else:  # finished before the progress line counted it as running
                queued.remove(k)
                progress.started([tasks[k].name])
            progress.finished(tasks[k].name, admit())
        return results


def _cause(error: BaseException) -> str:
    """The gist of a Ray error: the task's exception or how its worker died, in one line.

    A worker that cannot import the task's code (a cluster node without mapf-env) gets a hint.
    """
    cause = getattr(error, "cause", None)
    text = str(cause if isinstance(cause, BaseException) else error)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    name = type(cause if isinstance(cause, BaseException) else error).__name__
    gist = lines[-1] if lines else name
    if not gist.startswith(name) and ":" not in gist.split(" ")[0]:
        gist = f"{name}: {gist}"
    if "failed to import on the worker" in text:
        gist += " (install mapf-env with its extras on every node of the cluster)"
    return gist


def check_address(address: str) -> tuple[str, int] | None:
    """(host, port) of a --ray-address ("host:port", "ray://host:port"); None for "auto".

    ValueError naming the option for any other form.
    """
    if address == "auto":
        return None
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--ray-address must be host:port, ray://host:port or auto, got "
                         f"{address!r}")
    return host, int(port)


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """ValueError naming --ray-address unless its host accepts a TCP connection in `timeout`.

    Checked before ``ray.init``, which can wait minutes for a cluster that is not there.
    """
    target = check_address(address)
    if target is None:
        return
    try:
        socket.create_connection(target, timeout=timeout).close()
    except OSError as error:
        raise ValueError(f"--ray-address {address}: nothing answers at {target[0]}:"
                         f"{target[1]} ({error.strerror or error}); start the head node "
                         "with `ray start --head` or leave --ray-address out for a local "
                         "Ray") from None


def probe_cluster(address: str, timeout: float = PROBE_TIMEOUT_S) -> None:
    """ValueError naming --ray-address unless a trial ``ray.init(address)`` connects in time.

    ``ray.init`` retries an address that answers TCP but is no Ray head for minutes, and it
    must run in the main thread; so the trial runs in a child process that can be timed out.
    """
    import subprocess

    try:
        result = subprocess.run([sys.executable, "-c", _PROBE, address], capture_output=True,
                                text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        raise ValueError(f"--ray-address {address}: no Ray cluster answered within "
                         f"{timeout:.0f} s (is it a Ray head's GCS port, 6379 by default, or "
                         "a Ray Client server's, ray://host:10001?)") from None
    if result.returncode != 0:
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        raise ValueError(f"--ray-address {address}: cannot connect: "
                         f"{lines[-1] if lines else f'exit status {result.returncode}'}")
