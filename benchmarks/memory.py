"""Peak memory of a process and its children, as proportional set size (PSS), sampled.

``ru_maxrss`` of a parent and of its forked workers counts the pages they share once per
process (copy-on-write after ``fork``), so their sum overstates what the planner needs. The
PSS of a process charges each shared page in equal parts to the processes sharing it, so the
sum over a process tree is what the tree occupies. :class:`PssSampler` reads it from
``/proc/<pid>/smaps_rollup`` (Linux) for this process and every descendant, a few times a
second, and keeps the largest total.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

PROC = Path("/proc")


def pss_kib(pid: int) -> int:
    """PSS [KiB] of one process (0 if it is gone or unreadable)."""
    try:
        text = (PROC / str(pid) / "smaps_rollup").read_text()
    except OSError:
        return 0
    for line in text.splitlines():
        if line.startswith("Pss:"):
            return int(line.split()[1])
    return 0


def _parents() -> dict[int, int]:
    """Parent pid of every readable process."""
    out: dict[int, int] = {}
    for entry in PROC.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # Fields after the command name (which may contain spaces) in parentheses.
        rest = stat[stat.rindex(")") + 2 :].split()
        out[int(entry.name)] = int(rest[1])
    return out


def tree_pss_kib(root: int) -> int:
    """PSS [KiB] of ``root`` and all its descendants now."""
    parents = _parents()
    tree, frontier = {root}, [root]
    while frontier:
        parent = frontier.pop()
        kids = [pid for pid, ppid in parents.items() if ppid == parent and pid not in tree]
        tree.update(kids)
        frontier.extend(kids)
    return sum(pss_kib(pid) for pid in tree)


class PssSampler:
    """Context manager: the peak PSS [MiB] of this process tree while the block runs."""

    def __init__(self, interval_s: float = 0.2) -> None:
        self.interval_s = interval_s
        self.peak_mib = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def sample(self) -> None:
        """Take one reading now (the thread takes one every ``interval_s``)."""
        self.peak_mib = max(self.peak_mib, tree_pss_kib(os.getpid()) / 1024.0)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.sample()

    def __enter__(self) -> PssSampler:
        self.sample()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.sample()
