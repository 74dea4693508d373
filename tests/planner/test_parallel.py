"""Tests of :mod:`planner.parallel`: helper processes that cost only their own answer."""

from __future__ import annotations

import os
import time

from planner import parallel


def _pid() -> int:
    return os.getpid()


def _fail() -> None:
    raise ValueError("a helper's search went wrong")


def _slow(seconds: float) -> str:
    time.sleep(seconds)
    return "late"


def test_a_helper_runs_in_another_process_and_is_reused() -> None:
    parallel.warm(1)
    first = parallel.submit(_pid, helpers=1)
    assert first is not None
    pid = parallel.result(first, None)
    assert isinstance(pid, int) and pid != os.getpid()
    again = parallel.submit(_pid, helpers=1)
    assert again is not None
    assert parallel.result(again, 30.0) == pid  # the pool is kept between calls


def test_a_failing_helper_answers_none() -> None:
    future = parallel.submit(_fail, helpers=1)
    assert future is not None
    assert parallel.result(future, 30.0) is None


def test_a_late_helper_is_not_waited_for() -> None:
    future = parallel.submit(_slow, 2.0, helpers=1)
    assert future is not None
    assert parallel.result(future, 0.05) is None
    assert not future.done()  # answered before the helper did: not waited for
    assert parallel.result(future, None) == "late"  # it still finishes



def _use_a_helper() -> int:
    parallel.warm(1)
    return os.getpid()


def test_a_process_with_helpers_exits_when_its_pool_shuts_down() -> None:
    """A solver process (started by multiprocessing) that started helpers exits when its
    own pool tells it to: it stops its helpers first instead of waiting for them."""
    import multiprocessing
    import multiprocessing.connection
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
    try:
        pid = pool.submit(_use_a_helper).result(timeout=120)
        worker = next(iter(pool._processes.values()))
    finally:
        pool.shutdown(wait=False)
    # the sentinel is readable once the process has ended; is_alive() is not a sure sign,
    # since the pool's own thread reaps the same process (its waitpid may win, and ours
    # then sees no child and no exit code yet)
    ended = multiprocessing.connection.wait([worker.sentinel], timeout=60)
    assert ended, f"process {pid} hangs at exit waiting for its helpers"
