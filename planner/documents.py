"""Reading the documents users and earlier stages write: YAML or JSON, with one discipline.

Every file dcaswarm reads (scenarios, ``plan.json``, ``validation.json``, ``manifest.json``,
``--origins``) is parsed here, so each refuses the same things with one clear reason instead of
a traceback:

* a key given twice in one mapping (YAML and JSON alike; the last one would silently win);
* nesting deeper than :data:`MAX_DEPTH` (no dcaswarm document needs more than a handful of
  levels; Python's parsers would otherwise recurse until ``RecursionError``);
* more than :data:`MAX_NODES` values once YAML aliases are expanded (a "billion laughs"
  document of a few hundred bytes would otherwise keep every later step busy for hours);
* an integer with more digits than Python converts (``ValueError: Exceeds the limit``);
* text that is not UTF-8, YAML or JSON.

YAML is read with a safe loader that takes ``1.0e4`` / ``1e-3`` as numbers (YAML 1.2), not
strings (YAML 1.1).
"""

from __future__ import annotations

import json
import re
from enum import Enum
from pathlib import Path
from typing import Any

import yaml

from planner.errors import DocumentError

#: Deepest nesting of mappings and lists accepted in any document.
MAX_DEPTH = 32
#: Largest document read [bytes]; far above any real scenario, plan or report.
MAX_BYTES = 512 * 1024 * 1024
#: Most values (mappings, lists and scalars, aliases counted each time they are used) in one
#: document. The largest plan.json within :mod:`planner.limits` (N·K = 20,000) has ~0.3 M;
#: a "billion laughs" YAML (10⁹ values from 9 aliases) is refused after ~2.5 s here.
MAX_NODES = 5_000_000
_TOO_DEEP = f"not valid YAML/JSON (nested more than {MAX_DEPTH} levels deep)"
_TOO_BIG = f"not valid YAML/JSON (more than {MAX_NODES:,} values, YAML aliases expanded)"


class DocumentFormat(str, Enum):
    """How a document's text is parsed."""

    #: JSON (RFC 8259); ``NaN``/``Infinity`` are read as Python does, and refused by the schemas.
    JSON = "json"
    #: YAML 1.1 with YAML 1.2 floats, safe constructors only.
    YAML = "yaml"


class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 floats and duplicate keys refused."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:  # unhashable key: the base class reports it
                break
            if duplicate:
                line = key_node.start_mark.line + 1
                raise DocumentError("", f"duplicate key {key!r} (line {line})")
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise DocumentError("", f"duplicate key {key!r}")
        out[key] = value
    return out


def _check_depth(doc: Any) -> None:
    """Refuse nesting deeper than MAX_DEPTH or more than MAX_NODES values (iteratively: no
    recursion on hostile input)."""
    stack: list[tuple[Any, int]] = [(doc, 1)]
    nodes = 0
    while stack:
        node, depth = stack.pop()
        nodes += 1
        if nodes > MAX_NODES:
            raise DocumentError("", _TOO_BIG)
        if isinstance(node, dict):
            children: Any = node.values()
        elif isinstance(node, list):
            children = node
        else:
            continue
        if depth > MAX_DEPTH:
            raise DocumentError("", _TOO_DEEP)
        stack.extend((child, depth + 1) for child in children)


def _yaml_line(err: yaml.YAMLError) -> str:
    mark = getattr(err, "problem_mark", None)
    return "" if mark is None else f" (line {mark.line + 1})"


def parse_document(text: str, fmt: DocumentFormat, source: str = "") -> Any:
    """Parse ``text`` as ``fmt`` with the rules of the module docstring.

    Raises:
        DocumentError: naming ``source`` and what is wrong.
    """
    try:
        if fmt is DocumentFormat.JSON:
            doc = json.loads(text, object_pairs_hook=_no_duplicates)
        else:
            doc = yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)
    except DocumentError as err:
        raise DocumentError(source, err.reason) from None
    except RecursionError:
        raise DocumentError(source, _TOO_DEEP) from None
    except json.JSONDecodeError as err:
        raise DocumentError(source, f"not valid YAML/JSON (line {err.lineno})") from None
    except yaml.YAMLError as err:
        raise DocumentError(source, f"not valid YAML/JSON{_yaml_line(err)}") from None
    except ValueError as err:  # int() digit limit, bad escapes
        raise DocumentError(source, f"unreadable number or value ({err})") from None
    try:
        _check_depth(doc)
    except DocumentError as err:
        raise DocumentError(source, err.reason) from None
    return doc


def format_for(path: Path) -> DocumentFormat:
    """JSON for ``.json`` files, YAML (a superset of JSON) for anything else."""
    return DocumentFormat.JSON if path.suffix.lower() == ".json" else DocumentFormat.YAML


def read_document(path: str | Path, fmt: DocumentFormat | None = None) -> Any:
    """Read and parse the file at ``path`` (format from its suffix unless given).

    Raises:
        DocumentError: missing, a folder, unreadable, too large, not UTF-8, or refused by
            :func:`parse_document`; the message names the file.
    """
    path = Path(path)
    source = str(path)
    try:
        if path.stat().st_size > MAX_BYTES:
            raise DocumentError(source, f"larger than {MAX_BYTES // 2**20} MiB")
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DocumentError(source, "no such file") from None
    except IsADirectoryError:
        raise DocumentError(source, "cannot read: a folder, expected a file") from None
    except UnicodeDecodeError:
        raise DocumentError(source, "cannot read: not UTF-8 text") from None
    except OSError as err:
        reason = err.strerror or err.__class__.__name__
        raise DocumentError(source, f"cannot read: {reason}") from None
    return parse_document(text, fmt or format_for(path), source)
