"""The distributed engine: many independent jobs (Monte Carlo runs, batch scenarios) on Ray.

:class:`Engine` starts an embedded local Ray instance by default (``ray.init()``: no server to
set up; ``workers`` caps the CPUs it uses) or joins a running cluster (``address``: ``auto``,
``HOST:PORT`` of a head node, or ``ray://HOST:10001`` for Ray Client). :meth:`Engine.map` runs
one task per item, at most ``workers`` at a time when given, spread over the cluster's nodes,
and hands back each outcome as it finishes — the value, or the failure with its reason (an
exception in the task, a worker process that died) — so one failing job never loses the
others. Tasks must be top-level functions (Ray pickles them by reference); large shared inputs
go into Ray's object store once (``shared``) instead of once per task.

Every job's result depends on its inputs alone (each Monte Carlo run's seed comes from its run
index), so the results do not depend on the number of workers or nodes, nor on the order in
which tasks finish.

Loopback: Ray rewrites a bootstrap address on 127.0.0.1/localhost to the machine's external IP
(``ray._private.services.resolve_ip_for_localhost``), which cannot reach a cluster bound to the
loopback interface; for such addresses the engine keeps Ray on the loopback interface
(``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, the switch Ray reads for that).
"""

from __future__ import annotations

import logging
import os
import socket
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, Generic, TypeVar

from dcaswarm.errors import DcaswarmError, InputError

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

#: Ray's switch that keeps a local node on the loopback interface (see the module docstring).
_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
_LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
#: How long a cluster address gets to accept a TCP connection before it is refused [s].
PROBE_TIMEOUT_S = 5.0


class EngineError(DcaswarmError):
    """Ray could not be started or joined.

    Attributes:
        address: the cluster address asked for (None: an embedded local instance).
        reason: what Ray said.
    """

    def __init__(self, address: str | None, reason: str) -> None:
        self.address = address
        self.reason = reason
        where = "an embedded Ray instance" if address is None else f"Ray at {address}"
        super().__init__(f"could not start {where}: {reason}")


class Backend(str, Enum):
    """Where the jobs run."""

    #: In this process, one after another (the library default; no Ray).
    SERIAL = "serial"
    #: On Ray: an embedded local instance or a cluster.
    RAY = "ray"


@dataclass(frozen=True)
class EngineOptions:
    """``--workers`` / ``--ray-address``."""

    workers: int | None = None
    """Most jobs at a time (an embedded instance gets this many CPUs); None: all CPUs."""
    address: str | None = None
    """Ray cluster to join (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``); None: embedded."""

    def check(self) -> None:
        """Refuse unusable values before any stage (InputError naming the option)."""
        if self.workers is not None and not (isinstance(self.workers, int) and self.workers >= 1):
            raise InputError("--workers", f"{self.workers!r}: need a whole number ≥ 1")
        if self.address is not None and not self.address.strip():
            raise InputError("--ray-address", "empty address")

    def to_dict(self) -> dict[str, Any]:
        """JSON form (recorded with the results)."""
        return {"workers": self.workers, "address": self.address}


@dataclass(frozen=True)
class Outcome(Generic[R]):
    """One job's outcome."""

    index: int
    """Position of the job's item in the input."""
    value: R | None
    """The task's return value (None when it failed)."""
    error: str | None = None
    """Why the task failed (exception type and message, or the worker's death); None: ok."""
    node_id: str | None = None
    """Ray node the task ran on (None: serial)."""

    @property
    def ok(self) -> bool:
        """The task returned."""
        return self.error is None


def _located(fn: Callable[..., R], *args: Any) -> tuple[R, str]:
    """Run ``fn`` and report the node it ran on (the task body Ray executes)."""
    import ray

    return fn(*args), ray.get_runtime_context().get_node_id()


def probe(address: str | None, timeout_s: float = PROBE_TIMEOUT_S) -> None:
    """Refuse a ``HOST:PORT`` (or ``ray://HOST:PORT``) address where nothing accepts a TCP
    connection within ``timeout_s`` [s]: ``ray.init`` would wait for it without end (and
    ignore SIGINT). ``auto`` and addresses without a port are left to Ray.

    Raises:
        EngineError: nothing listens there (a job that could not start: exit code 1).
    """
    if address is None:
        return
    host, _, port = address.split("://", 1)[-1].rpartition(":")
    if not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as err:
        reason = f"nothing accepts connections at {host}:{port} ({err.strerror or err})"
        raise EngineError(address, reason) from None


def _stay_on_loopback() -> None:
    """Keep Ray's bootstrap address on the loopback interface (see the module docstring).

    Ray reads the switch when ``ray._private.ray_constants`` is first imported; if Ray is
    already imported in this process the constant is set as well.
    """
    os.environ[_LOOPBACK_ENV] = "0"
    constants = sys.modules.get("ray._private.ray_constants")
    if constants is not None:
        setattr(constants, "ENABLE_RAY_CLUSTER", False)  # noqa: B010 (a module of Ray's)


def _loopback(address: str | None) -> bool:
    if address is None:
        return False
    host = address.split("://", 1)[-1].rsplit(":", 1)[0].strip("[]")
    return host in _LOOPBACK_HOSTS


class Engine:
    """Ray for the jobs of one command (a context manager; see the module docstring)."""

    def __init__(self, options: EngineOptions | None = None) -> None:
        self.options = options or EngineOptions()
        self._started = False
        self.nodes: set[str] = set()
        """Ray node ids the tasks ran on."""

    def __enter__(self) -> Engine:
        opts = self.options
        probe(opts.address)
        if _loopback(opts.address):
            _stay_on_loopback()
        import ray

        kwargs: dict[str, Any] = {
            "log_to_driver": False,
            "configure_logging": False,
            "include_dashboard": False,
        }
        if opts.address is None:
            kwargs["num_cpus"] = opts.workers or os.cpu_count() or 1
            kwargs["_node_ip_address"] = "127.0.0.1"
        else:
            kwargs["address"] = opts.address
            del kwargs["include_dashboard"]
        start = time.perf_counter()
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError, TimeoutError) as err:
            raise EngineError(opts.address, str(err) or type(err).__name__) from err
        self._started = True
        log.info("Ray ready in %.1f s (%s)", time.perf_counter() - start, opts.address or "local")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._started:
            import ray

            ray.shutdown()
            self._started = False

    def put(self, value: Any) -> Any:
        """``value`` in Ray's object store once; pass the returned reference to every task."""
        import ray

        return ray.put(value)

    def map(self, fn: Callable[..., R], items: Sequence[T], *shared: Any) -> Iterator[Outcome[R]]:
        """``fn(item, *shared)`` for every item as Ray tasks (one CPU each, spread over the
        nodes, at most ``workers`` in flight); outcomes in the order they finish."""
        import ray

        limit = self.options.workers or len(items) or 1
        remote = ray.remote(_located).options(num_cpus=1, scheduling_strategy="SPREAD")
        pending: dict[Any, int] = {}
        queue = list(enumerate(items))
        queue.reverse()
        while queue or pending:
            while queue and len(pending) < limit:
                index, item = queue.pop()
                pending[remote.remote(fn, item, *shared)] = index
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = done[0]
            index = pending.pop(ref)
            yield self._collect(ref, index)

    def _collect(self, ref: Any, index: int) -> Outcome[Any]:
        import ray
        from ray import exceptions as rex

        try:
            value, node = ray.get(ref)
        except rex.RayTaskError as err:
            cause = err.cause if isinstance(err.cause, BaseException) else err
            return Outcome(index, None, f"{type(cause).__name__}: {cause}")
        except (rex.WorkerCrashedError, rex.NodeDiedError, rex.RayError) as err:
            return Outcome(index, None, f"worker died: {type(err).__name__}")
        self.nodes.add(node)
        return Outcome(index, value, None, node)
