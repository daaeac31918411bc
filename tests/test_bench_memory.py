"""The benchmarks' memory measure: PSS of a process tree counts children and shared pages once."""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Callable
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


def _peak_with_child(target: Callable[..., None]) -> float:
    """Peak PSS [MiB] of this process tree while a forked child runs ``target(ready, done)``,
    taken once the child is ready."""
    ctx = multiprocessing.get_context("fork")
    ready, done = ctx.Event(), ctx.Event()
    with PssSampler(interval_s=0.05) as sampler:
        child = ctx.Process(target=target, args=(ready, done))
        child.start()
        assert ready.wait(30)
        sampler.sample()
        done.set()
        child.join(30)
    return sampler.peak_mib


def _idle_peak() -> float:
    with PssSampler(interval_s=0.05) as sampler:
        pass
    return sampler.peak_mib


def test_a_child_allocation_is_counted() -> None:
    idle = _idle_peak()
    assert _peak_with_child(_hold) - idle >= 0.9 * BLOCK_MIB


def test_pages_shared_after_fork_are_counted_once() -> None:
    """A block the parent touched before forking is shared by the child: the tree's PSS grows
    by far less than a second copy (max RSS would count it twice)."""
    block = np.ones(BLOCK_MIB * MIB // 8)
    alone = _idle_peak()
    shared = _peak_with_child(_noop_wait)
    assert float(block.sum()) == block.size
    assert shared - alone < 0.5 * BLOCK_MIB


def _noop_wait(
    ready: multiprocessing.synchronize.Event, done: multiprocessing.synchronize.Event
) -> None:
    ready.set()
    done.wait(30)
