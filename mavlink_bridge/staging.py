"""All-or-nothing replacement of a group of outputs in a folder (an export's files).

Every new file is written into a temporary folder inside ``OUT`` (same file system, so renames
are atomic); :meth:`StagedOutputs.commit` then moves the old outputs aside, renames the new
ones into place with the *last* name (the manifest) last, and only after that do the old ones
go, with the temporary folder. Any failure before the last rename puts the old outputs back: a
reader finds the previous export, or nothing, never a mix. The temporary folder is always
removed. (Between the old manifest moving aside and the new one arriving a crash leaves no
manifest at all, which every reader refuses.)
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

log = logging.getLogger(__name__)

STAGING_PREFIX = ".export-"


class StagedOutputs:
    """A temporary folder in ``out`` whose top-level entries replace ``out``'s on commit.

    Args:
        out: the output folder.
        owned: top-level names the commit replaces: each is the staged one afterwards, or gone
            if nothing of that name was staged.
        last: the name moved into place last (and aside first): the manifest.
    """

    def __init__(self, out: Path, owned: Iterable[str], last: str) -> None:
        self.out = Path(out)
        self.owned = [n for n in dict.fromkeys(owned) if n != last]
        self.last = last
        self.root: Path | None = None

    def __enter__(self) -> StagedOutputs:
        self.out.mkdir(parents=True, exist_ok=True)
        self.root = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.out))
        (self.root / "new").mkdir()
        (self.root / "old").mkdir()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self.root is not None:
            shutil.rmtree(self.root, ignore_errors=True)
            self.root = None

    def path(self, rel: str) -> Path:
        """Where to write the new ``OUT/rel``."""
        assert self.root is not None, "use StagedOutputs as a context manager"
        return self.root / "new" / rel

    def commit(self) -> None:
        """Swap the staged outputs into place (see the module docstring); roll back on error."""
        assert self.root is not None, "use StagedOutputs as a context manager"
        new, old = self.root / "new", self.root / "old"
        moved: list[str] = []
        placed: list[str] = []
        try:
            for name in [self.last, *self.owned]:
                if os.path.lexists(self.out / name):
                    os.replace(self.out / name, old / name)
                    moved.append(name)
            for name in [*self.owned, self.last]:
                if os.path.lexists(new / name):
                    os.replace(new / name, self.out / name)
                    placed.append(name)
        except BaseException:
            self._roll_back(moved, placed)
            raise

    def _roll_back(self, moved: list[str], placed: list[str]) -> None:
        assert self.root is not None
        new, old = self.root / "new", self.root / "old"
        for name in reversed(placed):
            try:
                os.replace(self.out / name, new / name)
            except OSError as err:  # pragma: no cover (a second failure while rolling back)
                log.error("rollback: could not remove the new %s: %s", self.out / name, err)
        for name in reversed(moved):
            try:
                os.replace(old / name, self.out / name)
            except OSError as err:  # pragma: no cover
                log.error("rollback: could not restore %s: %s", self.out / name, err)
