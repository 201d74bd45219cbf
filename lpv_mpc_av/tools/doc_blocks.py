"""Generated blocks in the package's Markdown files (README.md, docs/*.md).

A block is the text between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->``; the generators
(:mod:`lpv_mpc_av.tools.readme_tables`, ``bench/measurements.py``, the ``--measurements`` option
of the benchmarks through :func:`recorded`) replace it, and the tests (``test/test_docs.py``)
read it back. Standard library only.
"""
from __future__ import annotations

import contextlib
import io
import os
import pathlib
import re
import shlex
import sys


class BlockError(ValueError):
    """A file lacks the block's markers, or has them more than once or out of order."""


def markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def _span(text: str, name: str) -> tuple[int, int]:
    begin, end = markers(name)
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise BlockError(f"needs exactly one {begin} ... {end} block")
    return text.index(begin) + len(begin), text.index(end)


def read_block(text: str, name: str) -> str:
    """The text inside block ``name`` (without its markers and surrounding newlines)."""
    a, b = _span(text, name)
    return text[a:b].strip("\n")


def replace_block(text: str, name: str, body: str) -> str:
    """``text`` with block ``name``'s content replaced by ``body``."""
    a, b = _span(text, name)
    return text[:a] + "\n" + body.strip("\n") + "\n" + text[b:]


def write_block(path: pathlib.Path | str, name: str, body: str) -> bool:
    """Replace block ``name`` in the file at ``path``; True when the file changed."""
    path = pathlib.Path(path)
    text = path.read_text()
    try:
        new = replace_block(text, name, body)
    except BlockError as exc:
        raise BlockError(f"{path}: {exc}") from None
    if new != text:
        path.write_text(new)
    return new != text


def block_names(text: str) -> list[str]:
    """The names of every block in ``text``, in order."""
    return re.findall(r"<!-- ([\w.:-]+):begin -->", text)


MEASUREMENTS = pathlib.Path(__file__).resolve().parents[2] / "docs" / "measurements.md"


class _Tee(io.StringIO):
    def __init__(self, stream):
        super().__init__()
        self.stream = stream

    def write(self, s):
        self.stream.write(s)
        return super().write(s)

    def flush(self):
        self.stream.flush()


def bench_command(script: str, argv: list[str], drop: tuple[str, ...] = ("--measurements",),
                  drop_with_value: tuple[str, ...] = ()) -> str:
    """``python bench/SCRIPT ARGS`` as typed, without the options that only choose where output
    goes (``drop``: flags; ``drop_with_value``: options and their values, ``--out DIR`` or ``--out=DIR``)."""
    kept, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a in drop or a.split("=", 1)[0] in drop_with_value and "=" in a:
            pass
        elif a in drop_with_value:
            skip = True
        else:
            kept.append(a)
    return "python " + shlex.join([script] + kept)


@contextlib.contextmanager
def recorded(name: str, command: str, enabled: bool = True, path: pathlib.Path | str = MEASUREMENTS):
    """Print as usual; when ``enabled``, also put everything printed into block ``name`` of
    docs/measurements.md, after the ``command`` that printed it and the machine's core count and
    load (timing figures depend on both)."""
    if not enabled:
        yield
        return
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        yield
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    machine = f"{os.cpu_count()} cores" + (f", load average {load[0]:.1f} at the end" if load else "")
    write_block(path, name, f"`{command}` ({machine}):\n\n" + tee.getvalue().strip("\n"))
    print(f"wrote block {name} of {path}", file=sys.stderr)
