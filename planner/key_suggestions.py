""" "Did you mean …?" for unknown keys of a document: the schema's own field names, nearest first.

:func:`model_keys` collects every field name (and alias) of a pydantic model and of the models
nested in it (through lists, unions and optionals); :func:`suggest` picks the closest one to a
misspelt key with :func:`difflib.get_close_matches`.
"""

from __future__ import annotations

import difflib
import functools
import typing
from collections.abc import Iterable

from pydantic import BaseModel

#: Similarity (difflib ratio) a known key needs to be suggested.
CUTOFF = 0.75


@functools.cache
def model_keys(model: type[BaseModel]) -> frozenset[str]:
    """Every field name and alias of ``model`` and of the models nested in its fields."""
    keys: set[str] = set()
    for name, info in model.model_fields.items():
        keys.add(name)
        if info.alias:
            keys.add(info.alias)
        for nested in _models_in(info.annotation):
            keys |= model_keys(nested)
    return frozenset(keys)


def _models_in(annotation: object) -> Iterable[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        yield annotation
        return
    for arg in typing.get_args(annotation):
        yield from _models_in(arg)


def suggest(key: object, known: Iterable[str]) -> str | None:
    """The known key closest to ``key`` (None when none is close enough or ``key`` is known)."""
    if not isinstance(key, str):
        return None
    candidates = sorted(set(known))
    if key in candidates:
        return None
    close = difflib.get_close_matches(key, candidates, n=1, cutoff=CUTOFF)
    return close[0] if close else None
