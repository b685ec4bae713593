"""The README's measured tables, kept equal to the records: each sits between two marker lines,

    <!-- stfbench table NAME: made by `stfbench table NAME --readme`; edit the records, not this -->
    ...
    <!-- end stfbench table NAME -->

and ``stfbench table NAME --readme README.md`` replaces what lies between them (nothing else in the file)
with the table as measured: the Markdown of :func:`~stfbench.tables.render` without the paper's rows
(they stay in the table's own files, in their own block), or the robustness table's Markdown. One way
to put a table in the README, so prose written around it survives a rerun of the study.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import StfbenchError
from ..formats import write_bytes_atomic


def begin(name: str) -> str:
    return f"<!-- stfbench table {name}: made by `stfbench table {name} --readme`; edit the records, not this -->"


def end(name: str) -> str:
    return f"<!-- end stfbench table {name} -->"


def _span(text: str, name: str, where: str) -> tuple[int, int]:
    """Where the content of ``name``'s block starts and ends in ``text`` (between the marker lines)."""
    starts = [m.end() for m in re.finditer(re.escape(begin(name)) + r"\n", text)]
    ends = [m.start() for m in re.finditer(r"^" + re.escape(end(name)) + r"$", text, re.M)]
    if len(starts) != 1 or len(ends) != 1 or ends[0] < starts[0]:
        raise StfbenchError(
            f"{where}: expected one block for table {name!r}, a line {begin(name)!r} and after it a line "
            f"{end(name)!r}; found {len(starts)} and {len(ends)}"
        )
    return starts[0], ends[0]


def block(text: str, name: str, where: str = "README") -> str:
    """What ``name``'s block of ``text`` holds now."""
    a, b = _span(text, name, where)
    return text[a:b]


def replace(text: str, name: str, content: str, where: str = "README") -> str:
    """``text`` with ``name``'s block holding ``content`` (a blank line before and after it); the rest
    of ``text`` unchanged."""
    a, b = _span(text, name, where)
    return text[:a] + "\n" + content.strip("\n") + "\n\n" + text[b:]


def refresh(path: Path, name: str, content: str) -> bool:
    """Put ``content`` in ``name``'s block of the file at ``path``, atomically; whether it changed."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise StfbenchError(f"--readme {path}: cannot read it ({e.strerror or e})") from None
    new = replace(text, name, content, where=str(path))
    if new != text:
        write_bytes_atomic(path, new.encode("utf-8"))
    return new != text
