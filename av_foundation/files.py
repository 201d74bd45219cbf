"""Reading a user's text file (parameter YAML, path CSV) with one clear error for anything unreadable."""
from __future__ import annotations

import pathlib


def read_text(path: pathlib.Path, what: str, error: type[ValueError]) -> str:
    """The text of ``path`` (UTF-8, a byte-order mark dropped); ``error`` naming ``what`` and the
    file for a missing file, a directory, non-UTF-8 or binary (NUL) bytes."""
    try:
        text = pathlib.Path(path).read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise error(f"cannot read {what} {path}: not a UTF-8 text file") from None
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if "\x00" in text:
        raise error(f"cannot read {what} {path}: binary data (NUL bytes)")
    return text
