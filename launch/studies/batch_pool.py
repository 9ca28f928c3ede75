"""A study's runs on the batch engine, on every core: `simulate --monte-carlo`'s draws and
`sweep`'s conditions.

The runs go to worker processes in chunks; each worker is handed the study once (its
initializer) and keeps one Batch (common.simulation.batch) for all its chunks, so that a plan is
lent from run to run and numba's cache is loaded once per worker. The progress goes to stderr.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, TypeVar, cast

from flotilla.common.simulation.batch import Batch
from flotilla.common.simulation.fleet import Engine
from flotilla.launch.studies.progress import Progress

MAX_JOBS = 256  # --jobs: processes at once

# runs a worker takes at a time: few enough that the progress moves, enough that a worker's
# start (numba's cache, the leader's messages) is paid once for many
CHUNK_RUNS = 25

_R = TypeVar("_R")
# work(*study, which, batch): the results of runs `which` of the study, one per run, in order
Work = Callable[..., Sequence[_R]]


def run_chunks(runs: int, jobs: int) -> list[range]:
    """The run numbers in chunks: at least two per job (so that a slow chunk does not keep a
    core idle at the end), at most CHUNK_RUNS each."""
    size = max(1, min(CHUNK_RUNS, -(-runs // (2 * jobs))))
    return [range(lo, min(runs, lo + size)) for lo in range(0, runs, size)]


def batch_runs(
    work: Work[_R], study: tuple[Any, ...], runs: int, jobs: int, engine: Engine, what: str
) -> list[_R]:
    """The results of runs 0 to `runs` - 1 of `study`, in order: `work` (a module's function,
    so that a worker can be handed it) on `jobs` processes, each with its Batch on `engine`;
    `what` names a run in the progress ("draws")."""
    chunks = run_chunks(runs, jobs)
    results: list[_R | None] = [None] * runs
    progress = Progress(runs, what)
    if jobs == 1:
        batch = Batch(engine)
        for which in chunks:
            results[which.start:which.stop] = work(*study, which, batch)
            progress.advance(len(which))
    else:
        with ProcessPoolExecutor(max_workers=min(jobs, len(chunks)), initializer=_worker,
                                 initargs=(work, study, engine)) as pool:
            futures = {pool.submit(_worker_runs, which): which for which in chunks}
            for f in as_completed(futures):
                which = futures[f]
                results[which.start:which.stop] = f.result()
                progress.advance(len(which))
    progress.close()
    return cast(list[_R], results)  # every chunk's runs filled in


_WORKER: tuple[Work[Any], tuple[Any, ...], Batch] | None = None  # a study's, in each worker


def _worker(work: Work[Any], study: tuple[Any, ...], engine: Engine) -> None:
    """A study's worker, given the study once: its chunks share one study and one batch."""
    global _WORKER
    _WORKER = (work, study, Batch(engine))


def _worker_runs(which: range) -> Sequence[Any]:
    assert _WORKER is not None
    work, study, batch = _WORKER
    return work(*study, which, batch)
