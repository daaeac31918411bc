"""MAVLink 2 signing keys: the one reader of a key file, for the streamer, the signed upload
and the simulated vehicles alike."""

from __future__ import annotations

import os
from pathlib import Path

from mavlink_bridge.errors import KeyFileError

#: Length of a MAVLink 2 signing secret [bytes].
KEY_BYTES = 32


def load_signing_key_file(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte key from a file holding 64 hex characters (whitespace ignored) or 32 bytes.

    Raises:
        BridgeError: unreadable, or neither form.
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as err:
        raise KeyFileError(str(path), f"cannot read ({err.strerror})") from None
    text = raw.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == KEY_BYTES:
        return raw
    raise KeyFileError(str(path), "need 64 hex characters or exactly 32 bytes")
