"""The benchmarks' memory measure: PSS of a process tree counts children and shared pages once."""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from memory import PssSampler, pss_kib, tree_pss_kib  # noqa: E402

KIB = 1024
#: Size of each test allocation [KiB].
BLOCK_KIB = 200 * 1024


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for {pid}")


def _hold(
    ready: multiprocessing.synchronize.Event, done: multiprocessing.synchronize.Event
) -> None:
    block = np.ones(BLOCK_KIB * KIB // 8)  # touched, so resident in the child only
    ready.set()
    done.wait(30)
    del block


def _wait(
    ready: multiprocessing.synchronize.Event, done: multiprocessing.synchronize.Event
) -> None:
    ready.set()
    done.wait(30)


def _with_child(target: Callable[..., None], measure: Callable[[int], None]) -> None:
    """Run ``measure(child_pid)`` while a forked child runs ``target(ready, done)``."""
    ctx = multiprocessing.get_context("fork")
    ready, done = ctx.Event(), ctx.Event()
    child = ctx.Process(target=target, args=(ready, done))
    child.start()
    try:
        assert ready.wait(30)
        assert child.pid is not None
        measure(child.pid)
    finally:
        done.set()
        child.join(30)


def test_a_child_allocation_is_counted() -> None:
    me = os.getpid()

    def measure(child: int) -> None:
        assert tree_pss_kib(me) - pss_kib(me) >= 0.9 * BLOCK_KIB
        with PssSampler(interval_s=0.05) as sampler:
            pass
        assert sampler.peak_mib * KIB >= pss_kib(me) + 0.9 * BLOCK_KIB

    _with_child(_hold, measure)


def test_pages_shared_after_fork_are_counted_once() -> None:
    """A block the parent touched before forking is shared with the child: the RSS of the two
    counts it twice, their summed PSS once."""
    block = np.ones(BLOCK_KIB * KIB // 8)
    me = os.getpid()

    def measure(child: int) -> None:
        assert _rss_kib(me) + _rss_kib(child) - tree_pss_kib(me) >= 0.9 * BLOCK_KIB

    _with_child(_wait, measure)
    assert float(block.sum()) == block.size
