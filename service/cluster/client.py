"""Distance matrices on a Dask distributed cluster (``SURFPLAN_DASK_SCHEDULER``).

Rows of a matrix are independent, so a large matrix is cut into tasks, each "these
source rows against these destinations on map M": a task carries the map id, the
store's path and point arrays, never a mesh.  The workers' side, the tasks and the
solvers they keep, is :mod:`service.cluster.worker`.

This is the replica's side: :class:`Cluster` submits the tasks and waits for them:

- a matrix whose sources and destinations overlap (a square matrix, the matrix of a
  plan) is computed over the union of its points, as the upper triangle only: a pair
  and its reverse are one search, as in the embedded engine, so the cluster does not
  do twice the work; other matrices go as blocks of full rows;
- tasks are cut by estimated cost (the squared chord of each pair) and the dearest
  run first (Dask priorities), so no worker is left with the long tail;
- the deadline travels as a wall-clock time (monotonic clocks differ between
  processes and hosts) and each worker converts it to its own clock, so a task stops
  itself; a request that times out or is cancelled also cancels its futures;
- a worker that dies mid-task has its tasks rerun elsewhere by the scheduler (the
  answer is the same: every pair is one deterministic search); a scheduler that
  cannot be reached answers 503 ``ClusterUnavailable`` at once, never a hang.

Every cell is computed by :meth:`planner.geodesic.SurfaceSolver.matrix` itself, so the
answer equals the embedded one, pair for pair.

A plan's matrix (:meth:`planner.geodesic.SurfaceSolver.bounded_matrix`) sends its exact
searches, each point's nearest others, as tasks of consecutive pairs
(:meth:`Cluster.pair_distances`, its ``pair_search``), nearest first; the edge bounds
and chains stay in the replica (cheap, and they need every point).  Those searches stop
at a time of their own (``exact_until``): what finished by then is kept, the tasks left
are cancelled and their pairs answered by the bounds.  A task names its robot profile,
and the worker prepares that surface once, as a replica does.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.cancel import CancelToken
from planner.errors import SolveTimeout
from planner.terrain import Profile
from service.cluster.worker import matrix_block, pair_block, worker_prepare
from service.compute.solvers import PairSearch
from service.core.errors import ClusterUnavailable

__all__ = ["Block", "Cluster", "connect", "split_matrix"]

log = logging.getLogger("surfplan.cluster")

_TASKS_PER_THREAD = 4  # tasks per worker thread: enough to balance, few enough to be cheap
_POLL_S = 0.2  # how often a waiting request looks at its deadline and the connection
_RECONNECT_EVERY_S = 2.0  # a lost scheduler is tried again at most this often
# a plan's exact pairs: tasks of at most this many pairs (each a few searches between
# near points), so that little is lost when their time is up
_PAIRS_PER_TASK = 32
_PREPARED_KEPT = 10_000  # (worker, map, profile) surfaces remembered as prepared


# -- the split ------------------------------------------------------------------------


@dataclass(frozen=True)
class Block:
    """One task: ``rows`` of ``points`` against ``cols`` of ``points``.

    ``rows`` and ``cols`` index the array of points the split was made over (the
    union of sources and destinations, or the sources and the destinations).
    """

    rows: NDArray[np.int64]
    cols: NDArray[np.int64]
    cost: float


@dataclass(frozen=True)
class _Split:
    """How a matrix is cut: the points the blocks index, and how to assemble the answer."""

    row_points: NDArray[np.float64]  # (P, 3)
    col_points: NDArray[np.float64]  # (Q, 3)
    blocks: list[Block]
    symmetric: bool  # row_points is col_points and only the upper triangle is computed
    src_index: NDArray[np.int64]  # (S,) row of each source in the assembled matrix
    dst_index: NDArray[np.int64]  # (D,) column of each destination


def split_matrix(sources: NDArray[np.float64], destinations: NDArray[np.float64] | None,
                 *, method: str, n_tasks: int) -> _Split:
    """Cut an ``(S, D)`` matrix into at most ``n_tasks`` blocks of about equal cost.

    Parameters
    ----------
    sources : (S, 3) float64
    destinations : (D, 3) float64, or None for ``sources``
    method : ``"extended"`` or ``"dijkstra"``
        An extended matrix is symmetric pair by pair (the solver searches each pair
        once, its ends in a canonical order), so overlapping point sets are computed
        as the upper triangle over their union when that is fewer cells.  A Dijkstra
        matrix goes as full rows (its reverse cells may differ in the last bits).
    n_tasks : int

    Returns
    -------
    split : the blocks (each a set of rows and columns) and the maps back to (S, D)
    """
    src = np.asarray(sources, dtype=np.float64).reshape(-1, 3)
    dst = src if destinations is None else np.asarray(destinations, dtype=np.float64
                                                      ).reshape(-1, 3)
    s, d = len(src), len(dst)
    if method == "extended":
        union, inverse = np.unique(np.vstack([src, dst]), axis=0, return_inverse=True)
        inverse = inverse.reshape(-1).astype(np.int64)
        u = len(union)
        if u * (u + 1) // 2 < s * d:
            return _triangle(union, inverse[:s], inverse[s:], n_tasks)
    span2 = np.sum((src[:, None, :] - dst[None, :, :]) ** 2, axis=2)
    row_cost = span2.sum(axis=1)
    cols = np.arange(d, dtype=np.int64)
    blocks = [Block(rows, cols, float(row_cost[rows].sum()))
              for rows in _cut(row_cost, n_tasks)]
    return _Split(src, dst, blocks, False, np.arange(s, dtype=np.int64), cols)


def _triangle(union: NDArray[np.float64], src_index: NDArray[np.int64],
              dst_index: NDArray[np.int64], n_tasks: int) -> _Split:
    u = len(union)
    span2 = np.sum((union[:, None, :] - union[None, :, :]) ** 2, axis=2)
    row_cost = np.triu(span2).sum(axis=1)  # row i computes its pairs (i, j >= i)
    blocks = []
    for rows in _cut(row_cost, n_tasks):
        first = int(rows[0])
        blocks.append(Block(rows, np.arange(first, u, dtype=np.int64),
                            float(row_cost[rows].sum())))
    return _Split(union, union, blocks, True, src_index, dst_index)


def _cut(row_cost: NDArray[np.float64], n_tasks: int) -> list[NDArray[np.int64]]:
    """Contiguous runs of rows of about equal total cost (at most ``n_tasks``)."""
    n = len(row_cost)
    n_tasks = max(1, min(n_tasks, n))
    cum = np.cumsum(row_cost + 1e-300)
    # row k goes to the run its cost midpoint falls in
    midpoint = (cum - 0.5 * (row_cost + 1e-300)) / cum[-1]
    run = np.minimum((midpoint * n_tasks).astype(np.int64), n_tasks - 1)
    edges = np.flatnonzero(np.diff(run)) + 1
    return [part.astype(np.int64) for part in np.split(np.arange(n), edges) if len(part)]


def _assemble(split: _Split, parts: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
    full = np.full((len(split.row_points), len(split.col_points)), np.inf)
    for block, part in zip(split.blocks, parts, strict=True):
        full[np.ix_(block.rows, block.cols)] = part
        if split.symmetric:
            full[np.ix_(block.cols, block.rows)] = part.T
    return full[np.ix_(split.src_index, split.dst_index)]


# -- the replica side -----------------------------------------------------------------


class Cluster:
    """A connection to a Dask scheduler that computes matrices: the
    :class:`service.compute.solvers.Offloader` of the solver cache.

    Parameters
    ----------
    address : str
        ``tcp://host:port`` of the scheduler.
    data_dir : Path
        The map store, as the workers see it (the same path on the shared volume).
    min_cells : int
        Matrices with fewer cells are computed in this process.
    connect_timeout_s : float
        How long a connection attempt may take.
    client : distributed.Client, optional
        An open client (tests); otherwise one is opened by :meth:`connect`.

    Attributes
    ----------
    cancelled_tasks : int
        Tasks this replica cancelled so far (past a deadline, on a cancellation or an
        error): the work a time limit cut short.
    """

    def __init__(self, address: str, data_dir: Path, *, min_cells: int,
                 connect_timeout_s: float = 10.0, client: Any = None) -> None:
        self.address = address
        self.data_dir = str(Path(data_dir).resolve())
        self.min_cells = int(min_cells)
        self.connect_timeout_s = float(connect_timeout_s)
        self._client = client
        self._lock = threading.Lock()
        self._failed_at = -_RECONNECT_EVERY_S  # when an attempt to connect last failed
        self.cancelled_tasks = 0  # tasks cancelled so far (a deadline, a cancellation, an error)
        # (worker, map, profile) surfaces the workers prepared for this replica
        self._prepared: set[tuple[str, str, Profile | None]] = set()

    # -- connection ---------------------------------------------------------------------

    def connect(self) -> None:
        """Open the connection now; raises :class:`ClusterUnavailable` if it cannot."""
        client = self._open(self.connect_timeout_s)
        with self._lock:
            self._client = client

    def _open(self, timeout_s: float) -> Any:
        from distributed import Client

        try:
            return Client(self.address, timeout=timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            with self._lock:
                self._failed_at = time.monotonic()
            raise self._unavailable("cannot reach the Dask scheduler", exc) from None

    def close(self) -> None:
        """Close the connection (a later matrix opens it again)."""
        with self._lock:
            client, self._client = self._client, None
        if client is not None:
            try:
                client.close(timeout=self.connect_timeout_s)
            except Exception as exc:  # closing a lost connection may fail; nothing to keep
                log.warning("closing the Dask client: %s", exc)

    def _unavailable(self, what: str, exc: BaseException | str | None = None
                     ) -> ClusterUnavailable:
        why = f": {exc}" if exc else ""
        return ClusterUnavailable(f"{what} at {self.address}{why}",
                                  {"reason": "cluster_unavailable", "scheduler": self.address},
                                  headers={"Retry-After": "2"})

    def _running_client(self, deadline: float | None = None) -> Any:
        """The connected client; a closed one is opened again (after a failure, at most
        every 2 s, and never for longer than the connection timeout or ``deadline``)."""
        with self._lock:
            client = self._client
            if client is not None and client.status == "running":
                return client
            if client is not None and client.status in ("connecting", "newly-created"):
                raise self._unavailable("the Dask scheduler is not connected (reconnecting)")
            if time.monotonic() - self._failed_at < _RECONNECT_EVERY_S:
                raise self._unavailable("the Dask scheduler is unreachable")
            self._client = None
        if client is not None:
            try:
                client.close(timeout=1)
            except Exception as exc:  # a client whose scheduler is gone may fail to close
                log.debug("closing the lost Dask client: %s", exc)
        timeout = self.connect_timeout_s
        if deadline is not None:
            timeout = max(0.5, min(timeout, deadline - time.monotonic()))
        fresh = self._open(timeout)
        with self._lock:
            if self._client is None:
                self._client = fresh
                return fresh
            other = self._client  # another thread reconnected meanwhile
        fresh.close()
        return other

    def workers(self, deadline: float | None = None) -> int:
        """Threads of the cluster's workers (0: no worker)."""
        client = self._running_client(deadline)
        try:
            return int(sum(client.nthreads().values()))
        except (OSError, TimeoutError) as exc:
            raise self._unavailable("the Dask scheduler did not answer", exc) from None

    # -- matrices ------------------------------------------------------------------------

    def wants(self, n_sources: int, n_destinations: int) -> bool:
        """Whether an ``(S, D)`` matrix goes to the cluster."""
        return n_sources * n_destinations >= self.min_cells

    def matrix(self, map_id: str, sources: NDArray[np.float64],
               destinations: NDArray[np.float64] | None = None, *, method: str = "extended",
               deadline: float | None = None, effort: str = "exact",
               cancel: threading.Event | None = None, profile: Profile | None = None
               ) -> NDArray[np.float64]:
        """``(S, D)`` distances of snapped points on stored map ``map_id`` (``profile``'s
        surface of it when given), on the cluster.

        ``deadline`` is a ``time.monotonic()`` value: past it the futures are cancelled
        and :class:`SolveTimeout` raised; so they are when ``cancel`` is set.
        """
        split = self.plan(sources, destinations, method=method, deadline=deadline)
        parts = self.run_blocks(map_id, split, method=method, effort=effort, deadline=deadline,
                                cancel=cancel, profile=profile)
        return _assemble(split, parts)

    def plan(self, sources: NDArray[np.float64], destinations: NDArray[np.float64] | None,
             *, method: str, deadline: float | None = None) -> _Split:
        """The split of a matrix for the cluster as it is now."""
        threads = self.workers(deadline)
        if threads == 0:
            raise self._unavailable("the Dask cluster has no workers")
        return split_matrix(sources, destinations, method=method,
                            n_tasks=_TASKS_PER_THREAD * threads)

    def run_blocks(self, map_id: str, split: _Split, *, method: str, effort: str,
                   deadline: float | None, cancel: threading.Event | None = None,
                   profile: Profile | None = None) -> list[NDArray[np.float64]]:
        """Submit one task per block, dearest first, and gather their answers in order."""
        client = self._running_client(deadline)
        wall = None if deadline is None else time.time() + (deadline - time.monotonic())
        order = sorted(range(len(split.blocks)), key=lambda k: -split.blocks[k].cost)
        futures: list[Any] = [None] * len(split.blocks)
        try:
            for rank, k in enumerate(order):
                block = split.blocks[k]
                futures[k] = client.submit(
                    matrix_block, self.data_dir, map_id, split.row_points[block.rows],
                    split.col_points[block.cols], method, effort, wall, profile,
                    priority=len(order) - rank, pure=False, retries=0)
            return self._wait(client, futures, deadline, cancel)
        finally:
            self._cancel(client, futures)

    def prepare(self, map_id: str, profiles: Sequence[Profile | None], *,
                timeout_s: float) -> None:
        """Have every worker load its kernels and prepare ``profiles``' surfaces of
        ``map_id`` before a plan's searches are timed (a replica prepares its own
        solvers before a time limit starts, too).

        Workers that did so for this replica before are not asked again (a warm
        cluster costs one call to the scheduler); waits at most ``timeout_s`` (a
        worker busy with a long task prepares when it is free, and the plan's pair
        tasks wait behind it anyway).  A fresh worker process loads its kernels in
        seconds (unless started with ``--preload service.cluster.worker``), and a large map
        takes as long to prepare there as in a replica.
        """
        deadline = time.monotonic() + timeout_s
        client = self._running_client(deadline)
        try:
            workers = list(client.nthreads())
        except (OSError, TimeoutError) as exc:
            raise self._unavailable("the Dask scheduler did not answer", exc) from None
        wanted = list(dict.fromkeys(profiles))
        with self._lock:
            cold = [w for w in workers
                    if any((w, map_id, p) not in self._prepared for p in wanted)]
        if not cold:
            return
        futures = {w: client.submit(worker_prepare, self.data_dir, map_id, wanted,
                                    workers=[w], allow_other_workers=False, pure=False,
                                    priority=1_000_000) for w in cold}
        changed = _on_done(list(futures.values()))
        while any(f.status == "pending" for f in futures.values()):
            left = deadline - time.monotonic()
            if left <= 0 or client.status != "running":
                break  # the plan goes on: its pair tasks wait behind the preparation
            changed.wait(min(left, _POLL_S))
            changed.clear()
        ready = [w for w, future in futures.items() if future.status == "finished"]
        with self._lock:
            if len(self._prepared) > _PREPARED_KEPT:  # workers come and go: start afresh
                self._prepared.clear()
            self._prepared.update((w, map_id, p) for w in ready for p in wanted)
        log.info("%d of %d workers prepared map %s", len(ready), len(cold), map_id)

    def pairs(self, map_id: str, profile: Profile | None = None) -> PairSearch:
        """The ``pair_search`` of a plan's bounded matrix on ``profile``'s surface of
        ``map_id``: :meth:`pair_distances` on this cluster."""
        return functools.partial(self.pair_distances, map_id, profile=profile)

    def pair_distances(self, map_id: str, a: NDArray[np.float64], b: NDArray[np.float64],
                       token: CancelToken, *, profile: Profile | None = None
                       ) -> NDArray[np.float64]:
        """Exact distance of each pair ``(a[k], b[k])`` of snapped points, as tasks.

        The pairs go in tasks of consecutive pairs, the first ones first (Dask
        priorities).  Once ``token`` is set (past its deadline, or cancelled) the
        answers of the finished tasks are kept, the other tasks cancelled and their
        pairs answered nan.

        Returns
        -------
        (K,) float64, nan for the pairs not answered, np.inf where no path joins a pair
        """
        out = np.full(len(a), np.nan)
        if len(a) == 0:
            return out
        deadline = token.deadline
        threads = self.workers(deadline)
        if threads == 0:
            raise self._unavailable("the Dask cluster has no workers")
        client = self._running_client(deadline)
        wall = None if deadline is None else time.time() + (deadline - time.monotonic())
        n_tasks = max(_TASKS_PER_THREAD * threads, -(-len(a) // _PAIRS_PER_TASK))
        runs = np.array_split(np.arange(len(a)), min(n_tasks, len(a)))
        futures: list[Any] = []
        try:
            for rank, run in enumerate(runs):
                futures.append(client.submit(
                    pair_block, self.data_dir, map_id, profile, a[run], b[run], wall,
                    priority=len(runs) - rank, pure=False, retries=0))
            for k, values in self._wait_partial(client, futures, token).items():
                out[runs[k]] = values
        finally:
            self._cancel(client, futures)
        return out

    def _wait_partial(self, client: Any, futures: list[Any], token: CancelToken
                      ) -> dict[int, NDArray[np.float64]]:
        """The answers of the tasks that finish before ``token`` is set, by index."""
        got: dict[int, NDArray[np.float64]] = {}
        pending = dict(enumerate(futures))
        changed = _on_done(futures)
        while pending:
            stop = token.cancelled
            if not stop:
                timeout = _POLL_S
                if token.deadline is not None:
                    timeout = max(0.0, min(timeout, token.deadline - time.monotonic()))
                if client.status != "running":
                    raise self._unavailable("lost the connection to the Dask scheduler")
                changed.wait(timeout)  # a task ended, or poll again
                changed.clear()
            finished = []
            for k, future in list(pending.items()):
                status = future.status
                if status == "finished":
                    finished.append(k)
                elif status == "error":
                    del pending[k]
                    if not isinstance(future.exception(), SolveTimeout):
                        self._raise_task_error(future)
                    # past its deadline on the worker's clock: its pairs stay unanswered
                elif status in ("cancelled", "lost"):
                    raise self._unavailable("the cluster dropped a matrix task "
                                            f"({status}; the scheduler may be gone)")
            if finished:
                try:
                    values = client.gather([pending[k] for k in finished], errors="raise")
                except (OSError, TimeoutError) as exc:
                    raise self._unavailable("could not fetch the matrix from the cluster",
                                            exc) from None
                for k, value in zip(finished, values, strict=True):
                    got[k] = value
                    del pending[k]
            if stop:
                break
        return got

    def _wait(self, client: Any, futures: list[Any], deadline: float | None,
              cancel: threading.Event | None) -> list[NDArray[np.float64]]:
        pending = list(futures)
        while pending:
            if cancel is not None and cancel.is_set():
                raise SolveTimeout("the distance matrix was cancelled")
            timeout = _POLL_S
            if deadline is not None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise SolveTimeout("the distance matrix did not finish within its time "
                                       "bound")
                timeout = min(timeout, remaining)
            if client.status != "running":
                raise self._unavailable("lost the connection to the Dask scheduler")
            try:  # wake when the first pending task ends (or poll again)
                pending[0].result(timeout=timeout)
            except Exception:  # a task's error is read from its status below
                pass
            still = []
            for future in pending:
                status = future.status
                if status == "error":
                    self._raise_task_error(future)
                elif status in ("cancelled", "lost"):
                    raise self._unavailable("the cluster dropped a matrix task "
                                            f"({status}; the scheduler may be gone)")
                elif status != "finished":
                    still.append(future)
            pending = still
        try:
            parts: list[NDArray[np.float64]] = client.gather(futures, errors="raise")
        except (OSError, TimeoutError) as exc:
            raise self._unavailable("could not fetch the matrix from the cluster", exc) from None
        return parts

    def _raise_task_error(self, future: Any) -> None:
        from distributed import KilledWorker

        exc = future.exception()
        if isinstance(exc, KilledWorker):
            raise self._unavailable("the cluster's workers kept dying on a matrix task",
                                    exc) from None
        raise exc

    def _cancel(self, client: Any, futures: list[Any]) -> None:
        live = [f for f in futures if f is not None and f.status == "pending"]
        if live and client.status == "running":
            try:
                client.cancel(live)
            except Exception as exc:  # the connection may be gone; the tasks stop at the deadline
                log.warning("cancelling matrix tasks: %s", exc)
                return
            with self._lock:
                self.cancelled_tasks += len(live)


def _on_done(futures: Sequence[Any]) -> threading.Event:
    """An event set whenever one of ``futures`` ends (finished, failed or cancelled)."""
    changed = threading.Event()
    for future in futures:
        future.add_done_callback(lambda _: changed.set())
    return changed


def connect(address: str | None, data_dir: Path, *, min_cells: int,
            connect_timeout_s: float) -> Cluster | None:
    """A connected :class:`Cluster`, or None without a scheduler address (embedded mode).

    Raises :class:`ClusterUnavailable` when the scheduler cannot be reached.
    """
    if not address:
        return None
    cluster = Cluster(address, data_dir, min_cells=min_cells,
                      connect_timeout_s=connect_timeout_s)
    cluster.connect()
    log.info("matrices above %d cells go to the Dask scheduler at %s", min_cells, address)
    return cluster
