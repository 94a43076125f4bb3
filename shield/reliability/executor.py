"""Run a cell function over many cells: serially, on a local process pool, or on Ray.

Cells are independent, so they are cut into chunks (one verifier call each) and farmed out.
Whatever the executor, the results come back in cell order and are the same (the cell
function is deterministic; the tests check it).

Resumable: with a cache directory, each finished chunk is appended to
``<cache_dir>/<fingerprint>.jsonl`` (one JSON line per chunk, keyed by a hash of its cells'
exact bounds, flushed and fsync'ed), so an interrupted run re-verifies only the chunks it had
not finished. Chunks are fixed slices of the cell list (chunk_size cells), so a resumed run
batches exactly as a clean one and gives the same results; cells appended to the list (more
missions) leave the earlier chunks, and their cache entries, unchanged. A half-written last
line (the process was killed mid-write) is dropped and its chunk redone.

Progress: a tqdm bar (on stderr) with cells done, rate and time left.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from shield.reliability.verdicts import CellResult

__all__ = ["CellFunction", "ExecutorSettings", "RunReport", "run_cells"]


class CellFunction(Protocol):
    """A picklable callable (lo (B, d), hi (B, d)) -> B CellResults, with a fingerprint
    that changes whenever its results could."""

    fingerprint: str

    def __call__(self, lo: np.ndarray, hi: np.ndarray) -> list[CellResult]: ...


@dataclass(frozen=True)
class ExecutorSettings:
    """kind: "serial" (in this process), "local" (process pool), "ray". workers: pool size
    (None = all cores). address: Ray cluster address (None = start or reuse a local one).
    chunk_size: cells per task (one batched verifier call); the same whatever the executor,
    so that the batches, and with them the results, do not depend on it (the affine engine
    batches the rows of a chunk: 16 amortises its per-step overhead, measured ~3x over 4).
    cache_dir: where finished cells are kept (None = no cache)."""

    kind: Literal["serial", "local", "ray"] = "local"
    workers: int | None = None
    address: str | None = None
    chunk_size: int = 16
    cache_dir: Path | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        if self.kind not in ("serial", "local", "ray"):
            raise ValueError(f"executor kind must be serial, local or ray, got {self.kind!r}")
        if self.chunk_size < 1 or (self.workers is not None and self.workers < 1):
            raise ValueError("executor chunk_size and workers must be >= 1")


@dataclass(frozen=True)
class RunReport:
    results: list[CellResult]
    n_cached: int
    n_computed: int


def chunk_key(fingerprint: str, lo: np.ndarray, hi: np.ndarray) -> str:
    """Cache key of one chunk: the exact float64 bounds of all its cells, in order, and the
    cell function's fingerprint."""
    h = hashlib.sha256(fingerprint.encode())
    h.update(np.ascontiguousarray(lo, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(hi, dtype=np.float64).tobytes())
    return h.hexdigest()[:32]


class _Cache:
    """Finished chunks: one JSON line per chunk, {"key": ..., "results": [...]}."""

    def __init__(self, directory: Path | None, fingerprint: str, d: int) -> None:
        self.entries: dict[str, list[CellResult]] = {}
        self.path = None if directory is None else Path(directory) / f"{fingerprint}.jsonl"
        if self.path is not None and self.path.exists():
            good, damaged = [], False
            for line in self.path.read_text().splitlines():
                try:
                    obj = json.loads(line)
                    self.entries[obj["key"]] = [CellResult.from_json(r, d) for r in obj["results"]]
                    good.append(line)
                except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                    damaged = True  # a line cut short by an interruption: that chunk is redone
            if damaged:
                # Rewrite without it, so that the next append starts on a fresh line.
                self.path.write_text("".join(line + "\n" for line in good))

    def add(self, key: str, results: Sequence[CellResult]) -> None:
        self.entries[key] = list(results)
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = json.dumps({"key": key, "results": [r.to_json() for r in results]}) + "\n"
        with self.path.open("a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())


def _call(fn: CellFunction, lo: np.ndarray, hi: np.ndarray) -> list[CellResult]:
    results = fn(lo, hi)
    if len(results) != lo.shape[0]:
        raise RuntimeError(f"cell function returned {len(results)} results for {lo.shape[0]}")
    return results


def _serial(fn, chunks) -> Iterator[tuple[int, list[CellResult]]]:
    for i, (lo, hi) in enumerate(chunks):
        yield i, _call(fn, lo, hi)


def _one_thread_per_worker() -> None:
    """Pool initializer: one BLAS/OpenMP thread per worker, so that W workers use W cores
    (as Ray does for its workers) instead of W times the BLAS default."""
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        pass


def _local(fn, chunks, workers: int | None) -> Iterator[tuple[int, list[CellResult]]]:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    n_workers = workers or os.cpu_count() or 1
    with ProcessPoolExecutor(max_workers=n_workers, initializer=_one_thread_per_worker) as pool:
        pending = {pool.submit(_call, fn, lo, hi): i for i, (lo, hi) in enumerate(chunks)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield pending.pop(future), future.result()
        finally:
            for future in pending:
                future.cancel()


def _ray(fn, chunks, address: str | None) -> Iterator[tuple[int, list[CellResult]]]:
    import ray

    started = False
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote_call = ray.remote(_call)
        fn_ref = ray.put(fn)
        refs = {remote_call.remote(fn_ref, lo, hi): i for i, (lo, hi) in enumerate(chunks)}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    yield refs.pop(ref), ray.get(ref)
        finally:
            for ref in refs:
                ray.cancel(ref)
    finally:
        if started:
            ray.shutdown()


def run_cells(
    fn: CellFunction,
    lo: np.ndarray,
    hi: np.ndarray,
    settings: ExecutorSettings = ExecutorSettings(),
    on_progress: Callable[[int, int], None] | None = None,
) -> RunReport:
    """Apply fn to every cell lo[i], hi[i] (N, d); results in cell order."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    n, d = lo.shape
    cache = _Cache(settings.cache_dir, fn.fingerprint, d)
    # Chunks are fixed slices of the whole cell list, whatever is cached: a batched verifier
    # may depend on which boxes share its call, so a chunk is only ever redone whole.
    bounds = [(s, min(s + settings.chunk_size, n)) for s in range(0, n, settings.chunk_size)]
    keys = [chunk_key(fn.fingerprint, lo[a:b], hi[a:b]) for a, b in bounds]
    todo = [c for c, key in enumerate(keys) if key not in cache.entries]
    n_cached = n - sum(bounds[c][1] - bounds[c][0] for c in todo)
    chunks = [(lo[bounds[c][0] : bounds[c][1]], hi[bounds[c][0] : bounds[c][1]]) for c in todo]
    if settings.kind == "serial" or len(chunks) <= 1 and settings.kind == "local":
        stream = _serial(fn, chunks)
    elif settings.kind == "local":
        stream = _local(fn, chunks, settings.workers)
    else:
        stream = _ray(fn, chunks, settings.address)
    from tqdm import tqdm

    bar = tqdm(
        total=n,
        initial=n_cached,
        unit="cell",
        disable=not settings.progress,
        desc="cells",
        smoothing=0.1,
    )
    try:
        for i, results in stream:
            cache.add(keys[todo[i]], results)
            bar.update(len(results))
            if on_progress is not None:
                on_progress(int(bar.n), n)
    finally:
        bar.close()
        close = getattr(stream, "close", None)
        if close is not None:
            close()
    results = [r for key in keys for r in cache.entries[key]]
    return RunReport(results, n_cached, n - n_cached)
