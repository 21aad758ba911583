"""One task per simulated supervisor, in parallel processes or on a Dask cluster.

Every study runs the same way: a list of independent tasks (one per person), each with its own
seed spawned from the study's seed by :class:`numpy.random.SeedSequence`, so a task's result
depends on its seed alone and the study's results are the same whatever the number of jobs or
where the tasks run. :func:`map_tasks` runs them:

* ``jobs=1``: in this process, one after another;
* ``jobs=N``: in N local processes (joblib's loky backend);
* ``scheduler="tcp://host:port"``: on an existing Dask cluster, through joblib's Dask backend
  (needs the optional extra ``pip install -e '.[dask]'``, i.e. ``distributed``).

A progress bar (tqdm) counts finished tasks when ``progress`` is a description. The simulator's
per-session warnings (a vehicle off course, about to be reset) are not printed from the tasks:
a study counts its resets in its tables instead.

Every task runs with its BLAS and OpenMP libraries on one thread (``threadpoolctl``), wherever
it runs. The tasks are the unit of parallelism, and a matrix product split over a different
number of threads sums in a different order: in-process with two BLAS threads against loky's
one-thread workers, the fitted OPTIMo parameters of the same person differed in the 15th digit
(measured on the TACtiC study's tiny protocol), so "the same results for any jobs" would
otherwise hold only to rounding.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["map_tasks", "task_seeds"]


def task_seeds(seed: int, n: int, salt: int = 0) -> list[np.random.SeedSequence]:
    """n independent seed sequences for the tasks of a study (``salt`` tells studies apart)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return np.random.SeedSequence([int(seed), int(salt)]).spawn(int(n))


def map_tasks(fn: Callable, tasks: Sequence[tuple], jobs: int = 1, scheduler: str | None = None,
              progress: str | None = None) -> list:
    """``[fn(*t) for t in tasks]``, in order, run as the module docstring says."""
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    tasks = list(tasks)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc=progress, unit="person", leave=False)
    try:
        if scheduler is None and jobs == 1:
            out = []
            for t in tasks:
                out.append(_quiet(fn, *t))
                if bar is not None:
                    bar.update(1)
            return out
        from joblib import Parallel, delayed, parallel_backend

        if scheduler is not None:
            try:
                from distributed import Client
            except ImportError:
                raise ValueError("--scheduler needs the optional Dask extra: pip install -e "
                                 "'.[dask]'") from None
            client = Client(scheduler, timeout="10s")
            try:
                with parallel_backend("dask"):
                    out = _run(Parallel(n_jobs=-1, return_as="generator"), delayed, fn, tasks,
                               bar)
            finally:
                client.close()
            return out
        return _run(Parallel(n_jobs=int(jobs), return_as="generator"), delayed, fn, tasks, bar)
    finally:
        if bar is not None:
            bar.close()


def _quiet(fn, *args):
    """``fn(*args)`` on one BLAS thread with the simulator's warnings held back (in whichever
    process runs it)."""
    from threadpoolctl import threadpool_limits

    log = logging.getLogger("hardware")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with threadpool_limits(limits=1):
            return fn(*args)
    finally:
        log.setLevel(level)


def _run(parallel, delayed, fn, tasks, bar) -> list:
    out = []
    for result in parallel(delayed(_quiet)(fn, *t) for t in tasks):
        out.append(result)
        if bar is not None:
            bar.update(1)
    return out
