"""The benchmarks' memory measure: PSS of a process tree counts children and shared pages once."""

from __future__ import annotations

import multiprocessing
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from memory import PssSampler  # noqa: E402

MIB = 1024**2
#: Size of each test allocation [MiB].
BLOCK_MIB = 200


def _hold(
    ready: multiprocessing.synchronize.Event, done: multiprocessing.synchronize.Event
) -> None:
    block = np.ones(BLOCK_MIB * MIB // 8)  # touched, so resident in the child only
    ready.set()
    done.wait(30)
    del block


def test_a_child_allocation_is_counted() -> None:
    ctx = multiprocessing.get_context("fork")
    ready, done = ctx.Event(), ctx.Event()
    with PssSampler(interval_s=0.05) as idle:
        pass
    with PssSampler(interval_s=0.05) as busy:
        child = ctx.Process(target=_hold, args=(ready, done))
        child.start()
        assert ready.wait(30)
        busy.sample()
        done.set()
        child.join(30)
    assert busy.peak_mib - idle.peak_mib >= 0.9 * BLOCK_MIB


def test_pages_shared_after_fork_are_counted_once() -> None:
    """A block the parent touched before forking is shared by the child: the tree's PSS grows
    by far less than a second copy (max RSS would count it twice)."""
    block = np.ones(BLOCK_MIB * MIB // 8)
    ctx = multiprocessing.get_context("fork")
    ready, done = ctx.Event(), ctx.Event()
    with PssSampler(interval_s=0.05) as alone:
        pass
    with PssSampler(interval_s=0.05) as shared:
        child = ctx.Process(target=_noop_wait, args=(ready, done))
        child.start()
        assert ready.wait(30)
        shared.sample()
        done.set()
        child.join(30)
    assert float(block.sum()) == block.size
    assert shared.peak_mib - alone.peak_mib < 0.5 * BLOCK_MIB


def _noop_wait(
    ready: multiprocessing.synchronize.Event, done: multiprocessing.synchronize.Event
) -> None:
    ready.set()
    done.wait(30)
