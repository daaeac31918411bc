"""The records of ``dcaswarm batch`` and the reports made of them.

One :class:`ScenarioResult` per scenario (with a :class:`CheckRecord` per check), gathered in a
:class:`BatchSummary` with the :class:`EngineRecord` of the Ray engine that ran them. The
summary is written as ``OUT/summary.json`` (:meth:`BatchSummary.to_dict`), ``OUT/summary.md``
(:func:`summary_markdown`) and, with ``--junit``, JUnit XML (:func:`junit_xml`).

``summary.json`` — schema ``dcaswarm-batch/1``::

    {
      "format": "dcaswarm-batch/1",
      "complete": true,              # false: interrupted (Ctrl-C) before every scenario finished
      "passed": false,               # every scenario passed (and the batch is complete)
      "wall_time_s": 41.2,           # the whole batch, Ray start-up included [s]
      "engine": {"backend": "ray",
                 "workers": 2,       # --workers (null: every CPU of the embedded instance or
                                     #   cluster)
                 "address": null,    # --ray-address (null: an embedded local instance)
                 "nodes": ["7df9…"]},  # Ray node ids the finished tasks ran on
      "options": {"mode": "track", "rate_hz": 20.0, "export": false,
                  "autopilot": null, "mission_margin": "auto"},
      "totals": {"scenarios": 3, "passed": 1, "failed": 1, "error": 1, "interrupted": 0},
      "scenarios": [                 # in the order given on the command line
        {"name": "paper_5",          # the scenario's name: its folder OUT/<name>/
         "source": "missions/paper_5.yaml",   # the file as given (after glob expansion)
         "status": "passed",         # passed | failed | error | interrupted
         "reason": null,             # why it did not pass (null when passed)
         "wall_time_s": 7.9,         # in its task: plan + validate (+ export) [s]; null when
                                     #   the task did not return
         "plan_status": "converged", # plan.json's status (null when unknown)
         "objective": 412.7,         # the paper objective of the plan (null: no trajectories)
         "min_separation_m": 5.03,   # closest approach in the validation replay [m] (null:
                                     #   not validated)
         "plan_min_separation_m": 5.8,   # closest approach at the plan points [m]
         "required_separation_m": 5.0,   # d [m]
         "checks": [{"name": "separation", "passed": true, "value": 5.03, "limit": 5.0,
                     "unit": "m"}, …],   # every check of validation.json; with --export also
                                     #   mission_validation.json's as "mission.<name>"
         "mission_replans": 0,       # --mission-margin auto replans (with --export)
         "node_id": "7df9…",         # Ray node the task ran on (null: it did not return)
         "files": ["figures/sim_force_ratio.png", …, "plan.json", "validation.json"]}
                                     # written in OUT/<name>/, relative paths
      ]
    }

JUnit: ``testsuites`` > one ``testsuite`` (name ``dcaswarm.batch``; ``tests``, ``failures``,
``errors``, ``skipped`` count test cases; ``time`` in seconds) > one ``testcase`` per scenario
(classname ``dcaswarm.batch``, name = scenario name, time = its wall time): a ``failure`` per
failed check (or one for a plan that is not flyable), an ``error`` for a scenario whose task
crashed, ``skipped`` for one the interruption left unfinished.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from dcaswarm.engine import Backend

#: ``format`` of ``summary.json``.
BATCH_FORMAT = "dcaswarm-batch/1"
SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
#: JUnit ``classname`` of every test case.
JUNIT_CLASSNAME = "dcaswarm.batch"
#: Characters XML 1.0 cannot hold (control characters other than tab, newline, return).
_XML_INVALID = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f]")


class ScenarioStatus(str, Enum):
    """How one scenario of a batch ended."""

    #: Planned collision-free and every validation check passed (with ``--export``, its
    #: missions also passed mission-mode validation and were exported).
    PASSED = "passed"
    #: The job ran and its result fails: no flyable plan, a failed check, or missions that
    #: fail mission-mode validation.
    FAILED = "failed"
    #: The job could not finish: its task raised, its worker died, or a stage it depends on
    #: (solver, physics engine, disk) failed.
    ERROR = "error"
    #: The batch was interrupted (Ctrl-C) before this scenario finished.
    INTERRUPTED = "interrupted"


def finite(value: float | int | None) -> float | int | None:
    """``value`` if it is a finite number, else None (JSON has no NaN or infinity)."""
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, int):
        return value
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class CheckRecord:
    """One check of a scenario's validation (as in ``validation.json``'s ``checks``)."""

    name: str
    """Check name (``separation``, ``max_speed``…; ``mission.<name>`` for mission mode)."""
    passed: bool
    """Its verdict."""
    value: float | int | None
    """Measured value, in :attr:`unit` (None where none exists)."""
    limit: float | int | None
    """What it is compared with, in :attr:`unit`."""
    unit: str
    """``m``, ``ratio`` or ``count``."""

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {
            "name": self.name,
            "passed": self.passed,
            "value": finite(self.value),
            "limit": finite(self.limit),
            "unit": self.unit,
        }

    def message(self) -> str:
        """``separation: value 4.727 m, limit 5 m`` (names the check, value and limit)."""
        unit = f" {self.unit}"
        return f"{self.name}: value {_num(self.value)}{unit}, limit {_num(self.limit)}{unit}"


@dataclass(frozen=True)
class ScenarioResult:
    """How one scenario of a batch ended (an element of ``summary.json``'s ``scenarios``)."""

    name: str
    """Scenario name (its folder ``OUT/<name>/``)."""
    source: str
    """The scenario file as given."""
    status: ScenarioStatus
    """passed / failed / error / interrupted."""
    reason: str | None = None
    """Why it did not pass; None when it passed."""
    wall_time_s: float | None = None
    """Time its task took: plan, validate (and export) [s]; None when the task did not return."""
    plan_status: str | None = None
    """The plan's status (``converged``, ``infeasible``…); None when unknown."""
    objective: float | None = None
    """The plan's paper objective (eq. 6); None without trajectories."""
    min_separation_m: float | None = None
    """Closest approach in the validation replay [m]; None when not validated."""
    plan_min_separation_m: float | None = None
    """Closest approach at the plan points [m]; None without trajectories."""
    required_separation_m: float | None = None
    """d, the scenario's ``separation_m`` [m]."""
    checks: tuple[CheckRecord, ...] = ()
    """Every check of the validation (and of the mission-mode validation, ``mission.*``)."""
    mission_replans: int = 0
    """Replans with more clearance for the missions (``--mission-margin auto``)."""
    node_id: str | None = None
    """Ray node the task ran on; None when it did not return."""
    files: tuple[str, ...] = ()
    """Files written in ``OUT/<name>/`` (relative POSIX paths)."""

    @property
    def failed_checks(self) -> list[CheckRecord]:
        """The checks that failed."""
        return [c for c in self.checks if not c.passed]

    def to_dict(self) -> dict[str, Any]:
        """JSON form (see the module docstring)."""
        return {
            "name": self.name,
            "source": self.source,
            "status": self.status.value,
            "reason": self.reason,
            "wall_time_s": finite(self.wall_time_s),
            "plan_status": self.plan_status,
            "objective": finite(self.objective),
            "min_separation_m": finite(self.min_separation_m),
            "plan_min_separation_m": finite(self.plan_min_separation_m),
            "required_separation_m": finite(self.required_separation_m),
            "checks": [c.to_dict() for c in self.checks],
            "mission_replans": self.mission_replans,
            "node_id": self.node_id,
            "files": list(self.files),
        }


@dataclass(frozen=True)
class EngineRecord:
    """The Ray engine a batch ran on."""

    workers: int | None
    """``--workers``: most tasks at a time (None: every CPU)."""
    address: str | None
    """``--ray-address`` (None: an embedded local instance)."""
    nodes: tuple[str, ...] = ()
    """Ray node ids the finished tasks ran on."""
    backend: str = Backend.RAY.value
    """Always ``ray``."""

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {
            "backend": self.backend,
            "workers": self.workers,
            "address": self.address,
            "nodes": list(self.nodes),
        }


@dataclass(frozen=True)
class Totals:
    """How many scenarios ended how."""

    scenarios: int
    passed: int
    failed: int
    error: int
    interrupted: int

    @classmethod
    def of(cls, results: Iterable[ScenarioResult]) -> Totals:
        """Count ``results`` by status."""
        statuses = [r.status for r in results]
        return cls(
            scenarios=len(statuses),
            passed=statuses.count(ScenarioStatus.PASSED),
            failed=statuses.count(ScenarioStatus.FAILED),
            error=statuses.count(ScenarioStatus.ERROR),
            interrupted=statuses.count(ScenarioStatus.INTERRUPTED),
        )

    def to_dict(self) -> dict[str, int]:
        """JSON form."""
        return {
            "scenarios": self.scenarios,
            "passed": self.passed,
            "failed": self.failed,
            "error": self.error,
            "interrupted": self.interrupted,
        }


@dataclass(frozen=True)
class BatchSummary:
    """A whole batch: every scenario's result, the engine, the options (``summary.json``)."""

    scenarios: tuple[ScenarioResult, ...]
    """One per scenario, in the order given."""
    engine: EngineRecord
    """Where the tasks ran."""
    wall_time_s: float
    """The whole batch, Ray start-up included [s]."""
    options: Mapping[str, Any] = field(default_factory=dict)
    """The options every scenario ran with (``BatchOptions.to_dict``)."""
    complete: bool = True
    """False: interrupted before every scenario finished."""

    @property
    def totals(self) -> Totals:
        """Counts by status."""
        return Totals.of(self.scenarios)

    @property
    def passed(self) -> bool:
        """Every scenario passed."""
        return self.complete and all(r.status is ScenarioStatus.PASSED for r in self.scenarios)

    def to_dict(self) -> dict[str, Any]:
        """The ``summary.json`` document (schema ``dcaswarm-batch/1``, module docstring)."""
        return {
            "format": BATCH_FORMAT,
            "complete": self.complete,
            "passed": self.passed,
            "wall_time_s": finite(self.wall_time_s),
            "engine": self.engine.to_dict(),
            "options": dict(self.options),
            "totals": self.totals.to_dict(),
            "scenarios": [r.to_dict() for r in self.scenarios],
        }


def _num(value: float | int | None, digits: int = 6) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if math.isfinite(value) else str(value)
    return str(value)


def _secs(value: float | None) -> str:
    return "—" if value is None else f"{value:.1f} s"


def _cell(text: str | None) -> str:
    """Text for one Markdown table cell (no pipes or line breaks)."""
    return "" if text is None else " ".join(text.split()).replace("|", "\\|")


def _overview_rows(summary: BatchSummary) -> list[str]:
    rows = [
        "| scenario | status | wall time | objective | min separation (d) | reason |",
        "|---|---|---:|---:|---:|---|",
    ]
    for r in summary.scenarios:
        sep = f"{_num(r.min_separation_m, 5)} m" if r.min_separation_m is not None else "—"
        if r.required_separation_m is not None:
            sep += f" ({_num(r.required_separation_m)} m)"
        rows.append(
            f"| {_cell(r.name)} | {r.status.value} | {_secs(r.wall_time_s)} | "
            f"{_num(r.objective, 7)} | {sep} | {_cell(r.reason)} |"
        )
    return rows


def _check_rows(result: ScenarioResult) -> list[str]:
    rows = [
        f"### {result.name} ({result.status.value}, `{_cell(result.source)}`)",
        "",
    ]
    if not result.checks:
        return [*rows, "no checks (not validated)", ""]
    rows += ["| check | result | value | limit | unit |", "|---|---|---:|---:|---|"]
    for c in result.checks:
        verdict = "pass" if c.passed else "**FAIL**"
        rows.append(f"| {c.name} | {verdict} | {_num(c.value)} | {_num(c.limit)} | {c.unit} |")
    return [*rows, ""]


def summary_markdown(summary: BatchSummary) -> str:
    """``OUT/summary.md``: the overview table, every scenario's checks, totals and engine."""
    t, e = summary.totals, summary.engine
    state = "complete" if summary.complete else "**interrupted**"
    lines = [
        "# dcaswarm batch",
        "",
        f"{t.scenarios} scenarios: {t.passed} passed, {t.failed} failed, {t.error} error, "
        f"{t.interrupted} interrupted ({state}, {summary.wall_time_s:.1f} s).",
        "",
        *_overview_rows(summary),
        "",
        "## Checks",
        "",
    ]
    for result in summary.scenarios:
        lines += _check_rows(result)
    lines += [
        "## Engine",
        "",
        f"Ray, {'embedded' if e.address is None else f'cluster at `{e.address}`'}, "
        f"workers {e.workers if e.workers is not None else 'all CPUs'}; "
        f"nodes: {', '.join(f'`{n}`' for n in e.nodes) or 'none'}.",
        "",
    ]
    return "\n".join(lines)


def _xml_text(text: str) -> str:
    return _XML_INVALID.sub("?", text)


def _testcase(suite: ET.Element, result: ScenarioResult) -> None:
    case = ET.SubElement(
        suite,
        "testcase",
        classname=JUNIT_CLASSNAME,
        name=result.name,
        time=f"{result.wall_time_s or 0.0:.3f}",
        file=_xml_text(result.source),
    )
    reason = _xml_text(result.reason or "")
    if result.status is ScenarioStatus.ERROR:
        ET.SubElement(case, "error", message=reason, type="error").text = reason
    elif result.status is ScenarioStatus.INTERRUPTED:
        ET.SubElement(case, "skipped", message=reason or "interrupted")
    elif result.status is ScenarioStatus.FAILED:
        failed = result.failed_checks
        for check in failed:
            message = _xml_text(check.message())
            ET.SubElement(case, "failure", message=message, type="check").text = message
        if not failed:  # no failed check: the plan itself (not flyable) or the missions
            ET.SubElement(case, "failure", message=reason, type="scenario").text = reason


def junit_xml(summary: BatchSummary) -> bytes:
    """The JUnit XML report (see the module docstring), UTF-8 with an XML declaration."""
    t = summary.totals
    counts = {
        "tests": str(t.scenarios),
        "failures": str(t.failed),
        "errors": str(t.error),
        "skipped": str(t.interrupted),
        "time": f"{summary.wall_time_s:.3f}",
    }
    root = ET.Element("testsuites", {"name": "dcaswarm batch", **counts})
    suite = ET.SubElement(root, "testsuite", {"name": JUNIT_CLASSNAME, **counts})
    props = ET.SubElement(suite, "properties")
    for key, value in summary.engine.to_dict().items():
        text = ",".join(value) if isinstance(value, list) else ("" if value is None else str(value))
        ET.SubElement(props, "property", name=f"engine.{key}", value=text)
    for result in summary.scenarios:
        _testcase(suite, result)
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def check_records(checks: Sequence[Any], prefix: str = "") -> tuple[CheckRecord, ...]:
    """:class:`CheckRecord` of each of ``checks`` (``sim.checks.Check``), names prefixed."""
    return tuple(
        CheckRecord(
            name=f"{prefix}{c.name}",
            passed=bool(c.passed),
            value=finite(c.value),
            limit=finite(c.limit),
            unit=str(getattr(c.unit, "value", c.unit)),
        )
        for c in checks
    )
