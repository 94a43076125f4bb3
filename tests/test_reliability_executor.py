"""Executors give the same results; the cache resumes an interrupted run; cell splitting."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from shield.reliability.executor import ExecutorSettings, run_cells
from shield.reliability.reference import ThresholdVerifier
from shield.reliability.verdicts import CellResult, VerifyCells, verdict_outcome


@dataclass(frozen=True)
class Checkerboard:
    """A pure cell function: verified when floor(10 * centre_x) is even; it can be told to
    fail on one cell the first time (to simulate an interruption) and logs its calls."""

    calls_dir: str
    fail_at_x: float | None = None
    fingerprint: str = "checkerboard-v1"

    def __call__(self, lo, hi):
        out = []
        for a, b in zip(lo, hi, strict=True):
            centre = 0.5 * (a + b)
            if self.fail_at_x is not None and abs(centre[0] - self.fail_at_x) < 1e-12:
                raise RuntimeError("interrupted")
            ok = int(np.floor(10 * centre[0])) % 2 == 0
            status = "verified" if ok else "violated"
            boxes = (a[None], b[None]) if ok else (np.zeros((0, a.size)), np.zeros((0, a.size)))
            out.append(CellResult(status, boxes[0], boxes[1], 1, f"x={centre[0]:.3f}"))
        with open(Path(self.calls_dir) / f"{lo[0, 0]!r}.call", "w") as f:
            f.write(str(len(lo)))
        return out


def _cells(n=40):
    lo = np.column_stack([np.linspace(0, 1, n, endpoint=False), np.zeros(n)])
    return lo, lo + np.array([1.0 / n, 0.1])


def _computed(calls_dir: Path) -> int:
    total = sum(int(p.read_text()) for p in calls_dir.glob("*.call"))
    for p in calls_dir.glob("*.call"):
        p.unlink()
    return total


def _same(a, b):
    return len(a) == len(b) and all(x.same_as(y) for x, y in zip(a, b, strict=True))


def test_serial_and_local_pool_agree_and_progress_is_reported(tmp_path):
    lo, hi = _cells()
    fn = Checkerboard(str(tmp_path))
    serial = run_cells(fn, lo, hi, ExecutorSettings(kind="serial", chunk_size=7, progress=False))
    seen = []
    pool = run_cells(
        fn,
        lo,
        hi,
        ExecutorSettings(kind="local", workers=2, chunk_size=3, progress=True),
        on_progress=lambda d, n: seen.append((d, n)),
    )
    assert _same(serial.results, pool.results)
    assert [r.status for r in serial.results[:8]] == ["verified"] * 4 + ["violated"] * 4
    assert seen[-1] == (40, 40) and len(seen) == 14


def test_interrupted_run_resumes_from_the_cache(tmp_path):
    lo, hi = _cells()
    calls = tmp_path / "calls"
    calls.mkdir()
    cache = tmp_path / "cache"
    settings = ExecutorSettings(kind="serial", chunk_size=4, cache_dir=cache, progress=False)
    clean = run_cells(
        Checkerboard(str(calls)), lo, hi, ExecutorSettings(kind="serial", progress=False)
    )
    _computed(calls)
    failing = Checkerboard(str(calls), fail_at_x=float(0.5 * (lo[22, 0] + hi[22, 0])))
    with pytest.raises(RuntimeError, match="interrupted"):
        run_cells(failing, lo, hi, settings)
    assert _computed(calls) == 20  # chunks 0..4 finished before the chunk holding cell 22
    # A line cut short by a kill is ignored (that cell is redone).
    cache_file = next(cache.glob("*.jsonl"))
    lines = cache_file.read_text().splitlines()
    cache_file.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:25])
    resumed = run_cells(Checkerboard(str(calls)), lo, hi, settings)
    assert resumed.n_cached == 16 and resumed.n_computed == 24  # the torn chunk is redone
    assert _computed(calls) == 24
    assert _same(resumed.results, clean.results)
    again = run_cells(Checkerboard(str(calls)), lo, hi, settings)
    assert again.n_cached == 40 and _computed(calls) == 0
    assert len(cache_file.read_text().splitlines()) == 10  # one line per chunk
    # More cells appended: the earlier chunks come from the cache.
    lo2, hi2 = np.vstack([lo, lo[:3] + 5]), np.vstack([hi, hi[:3] + 5])
    grown = run_cells(Checkerboard(str(calls)), lo2, hi2, settings)
    assert grown.n_cached == 40 and grown.n_computed == 3
    assert _same(grown.results[:40], clean.results)


@pytest.mark.integration
def test_ray_gives_the_same_results(tmp_path):
    ray = pytest.importorskip("ray")
    lo, hi = _cells(24)
    fn = Checkerboard(str(tmp_path))
    serial = run_cells(fn, lo, hi, ExecutorSettings(kind="serial", progress=False))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = run_cells(fn, lo, hi, ExecutorSettings(kind="ray", chunk_size=6, progress=False))
    finally:
        ray.shutdown()
    assert _same(serial.results, remote.results)


class _Reach:
    """Stand-ins for the closed-loop verifier's typed verdicts (matched by class name)."""


class Verified(_Reach):
    pass


class Unknown(_Reach):
    pass


def test_verdict_outcomes():
    assert verdict_outcome("verified") == "verified" and verdict_outcome(Verified()) == "verified"
    assert verdict_outcome(Unknown()) == "unknown" and verdict_outcome("unsafe") == "violated"


def test_splitting_credits_the_verified_part_within_the_budget():
    verifier = ThresholdVerifier(0.3)
    lo = np.array([[0.0] + [0.0] * 7, [0.25] + [0.0] * 7, [0.5] + [0.0] * 7])
    hi = lo + np.array([0.1, 0.1, 0, 0, 0, 0, 0, 0])
    plain = VerifyCells(verifier)(lo, hi)
    assert [r.status for r in plain] == ["verified", "unknown", "violated"]
    # Budget 3: the cell and its two halves; [0.25, 0.30] is proven safe, the rest unknown.
    partial = VerifyCells(verifier, split_budget=3)(lo, hi)
    assert [r.status for r in partial] == ["verified", "partial", "violated"]
    assert partial[1].boxes_checked == 3
    np.testing.assert_allclose(partial[1].verified_lo[:, 0], [0.25])
    np.testing.assert_allclose(partial[1].verified_hi[:, 0], [0.30])
    # A larger budget goes on splitting and finds boxes wholly past the threshold.
    deep = VerifyCells(verifier, split_budget=15)(lo, hi)[1]
    assert deep.status == "violated" and deep.boxes_checked <= 15
    assert np.all(deep.verified_hi[:, 0] <= 0.3)
    assert VerifyCells(verifier).fingerprint != VerifyCells(verifier, split_budget=15).fingerprint
