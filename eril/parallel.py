"""Running independent work units in parallel: a process pool here (default), or Ray.

``eril collect`` (shards of episodes) and ``eril evaluate`` (units of rollouts) hand their work
units to :func:`run_units`, which returns each unit's result as it finishes, in any order; the
caller writes it (atomically, as before) and a rerun skips what was written. Units are seeded by
their own identity, never by the worker that runs them, so every backend and worker count gives
the same results, bit for bit.

- ``local`` (default): this process and ``workers - 1`` ``spawn`` pool processes on this
  machine (fresh interpreters: no GL context or OMPL state shared) run the units; with
  ``workers`` = 1 this process alone.
- ``ray``: each unit is a Ray task (one CPU). Without ``address`` a local Ray instance with
  ``workers`` CPUs is started for the command and stopped after it; with ``address`` (``auto``,
  ``ray://host:10001``, ``host:6379``) the units run on that cluster, on as many CPUs as it
  has. A unit whose worker dies or that raises is retried up to ``retries`` times; units that
  still fail are reported together in one :class:`UnitsFailedError` once every other unit has
  finished and been written, so a rerun redoes only those. Ray is an optional dependency
  (``pip install -e '.[ray]'``); every node needs the same eril installed and the same paths to
  the inputs a unit reads (policy checkpoints: a shared filesystem); results come back to this
  process, which writes them.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from eril.errors import ConfigError, ErilError

BACKENDS = ("local", "ray")
# Environment a Ray worker needs as the driver has it (headless rendering).
_FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "OMP_NUM_THREADS")


def die_with_parent() -> None:
    """Make this (worker) process die when the process that started it dies (Linux
    PR_SET_PDEATHSIG): after a kill -9 of a command no worker goes on writing or computing."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class UnitsFailedError(ErilError):
    """Work units that failed on every try; the others finished and were written."""


@dataclass(frozen=True)
class ParallelConfig:
    """Where work units run: ``backend`` in :data:`BACKENDS`, with ``workers`` processes (local, or
    the CPUs of a local Ray instance); ``address`` of an existing Ray cluster; ``retries`` of a
    failed unit (Ray)."""

    backend: str = "local"
    workers: int = 1
    address: str | None = None
    retries: int = 2

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(f"unknown --backend {self.backend!r}; the backends are: {', '.join(BACKENDS)}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ConfigError(f"--workers must be an integer of at least 1, got {self.workers!r}")
        if self.address is not None and self.backend != "ray":
            raise ConfigError("--address names a Ray cluster: use it with --backend ray")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or self.retries < 0:
            raise ConfigError(f"retries must be an integer >= 0, got {self.retries!r}")
        if self.backend == "ray":
            require_ray()


def require_ray() -> Any:
    """The ``ray`` module, or ConfigError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs Ray: pip install -e '.[ray]' (or pip install ray)") from None
    return ray


def run_units(
    fn: Callable[[Any], Any],
    jobs: Iterable[Any],
    config: ParallelConfig,
    initializer: Callable[[], None] | None = None,
    describe: Callable[[Any], str] = repr,
) -> Iterator[Any]:
    """``fn(job)`` for every job, yielded as each finishes (any order).

    ``fn`` and ``initializer`` must be importable module-level functions (they run in other
    processes); ``initializer`` runs once in each other worker process before its first unit,
    never in this one (the local backend runs units here too: set this process up as needed).
    ``describe(job)`` names a unit in error messages.
    """
    jobs = list(jobs)
    if config.backend == "ray":
        yield from _ray_units(fn, jobs, config, initializer, describe)
    else:
        yield from _local_units(fn, jobs, config.workers, initializer)


@dataclass
class _Failed:
    error: BaseException


def _local_units(
    fn: Callable[[Any], Any], jobs: list[Any], workers: int, initializer: Callable[[], None] | None
) -> Iterator[Any]:
    """This process is one of the ``workers``: it runs units itself while ``workers - 1`` pool
    processes run others. A pool process takes about 2 s to start (imports: torch, MuJoCo, ...);
    this process is warm, so work starts at once, and a short command does not wait for a pool.
    A pool process's result is handed on when this process is between units (the pool is fed the
    next unit at once, from its result thread); a kill loses at most those results, which a rerun
    redoes."""
    children = min(workers - 1, len(jobs) - 1)
    if children <= 0:
        yield from map(fn, jobs)
        return
    import multiprocessing as mp
    import queue
    from collections import deque

    # spawn: fresh interpreters, no GL context or OMPL state shared with this process
    pool = mp.get_context("spawn").Pool(children, initializer=initializer)
    todo = deque(jobs)  # the next unit goes to whichever worker is free first (deque ops are atomic)
    finished: queue.SimpleQueue = queue.SimpleQueue()  # the pool's results, put by its result thread

    def feed() -> None:  # one more unit to the pool (from its result thread: no wait for this process)
        try:
            job = todo.popleft()
        except IndexError:
            return
        pool.apply_async(fn, (job,), callback=done, error_callback=failed)

    def done(result: Any) -> None:
        finished.put(result)
        feed()

    def failed(error: BaseException) -> None:
        finished.put(_Failed(error))

    try:
        for _ in range(children):
            feed()
        for _ in range(len(jobs)):
            try:
                result = finished.get_nowait()
            except queue.Empty:
                try:
                    job = todo.popleft()
                except IndexError:
                    result = finished.get()  # nothing left to run here: wait for the pool
                else:
                    result = fn(job)  # this process's share
            if isinstance(result, _Failed):
                raise result.error
            yield result
    finally:
        pool.terminate()
        pool.join()


_INITIALIZED: set[str] = set()  # in a Ray worker process: the initializers that have run there


def _call(fn: Callable[[Any], Any], initializer: Callable[[], None] | None, job: Any) -> Any:
    """One unit in a Ray worker: the worker's initializer first (once per process), then ``fn``."""
    if initializer is not None:
        key = f"{initializer.__module__}.{initializer.__qualname__}"
        if key not in _INITIALIZED:
            initializer()
            _INITIALIZED.add(key)
    return fn(job)


def _ray_units(
    fn: Callable[[Any], Any],
    jobs: list[Any],
    config: ParallelConfig,
    initializer: Callable[[], None] | None,
    describe: Callable[[Any], str],
) -> Iterator[Any]:
    ray = require_ray()
    started = False
    if not ray.is_initialized():
        env = {k: os.environ[k] for k in _FORWARDED_ENV if k in os.environ}
        kwargs: dict[str, Any] = {"runtime_env": {"env_vars": env}} if env else {}
        if config.address is None:
            kwargs.update(num_cpus=config.workers, include_dashboard=False)
        ray.init(address=config.address, log_to_driver=False, **kwargs)
        started = True
    task = ray.remote(num_cpus=1, max_retries=config.retries, retry_exceptions=True)(_call)
    pending = {task.remote(fn, initializer, job): job for job in jobs}
    failures: list[tuple[Any, BaseException]] = []
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(done[0])
            try:
                result = ray.get(done[0])
            except (ray.exceptions.RayError, ErilError) as exc:
                failures.append((job, exc))
                continue
            yield result
    finally:
        for ref in pending:  # the caller stopped early (an error, ctrl-c): nothing more to run
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()
    if failures:
        job, exc = failures[0]
        cause = getattr(exc, "cause", None) or exc
        first = str(cause).strip().splitlines()[-1] if str(cause).strip() else type(cause).__name__
        raise UnitsFailedError(
            f"{len(failures)} of {len(jobs)} work units failed after {config.retries + 1} tries each "
            f"({', '.join(describe(j) for j, _ in failures[:5])}{', ...' if len(failures) > 5 else ''}); first: "
            f"{type(cause).__name__}: {first}. The other units finished and were written: rerun the same command "
            "to redo the failed ones"
        )
