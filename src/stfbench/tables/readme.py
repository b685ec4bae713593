"""The README's measured tables, kept equal to the records: each sits between two marker lines,

    <!-- stfbench table NAME: made by `stfbench table NAME --readme README.md`; edit the records, not this -->
    ...
    <!-- end stfbench table NAME -->

and ``stfbench table NAME --readme README.md`` replaces what lies between them (nothing else in the file,
whose line endings are kept) with the table as measured: the Markdown of :func:`~stfbench.tables.render`
without the paper's rows (they stay in the table's own files, in their own block), or the robustness
table's Markdown. One way to put a table in the README, so prose written around it survives a rerun of
the study.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import StfbenchError
from ..formats import write_bytes_atomic


def begin(name: str) -> str:
    made = f"`stfbench table {name} --readme README.md`"
    return f"<!-- stfbench table {name}: made by {made}; edit the records, not this -->"


def end(name: str) -> str:
    return f"<!-- end stfbench table {name} -->"


def _line(marker: str) -> re.Pattern:
    """``marker`` alone on its line (trailing blanks allowed), and the line's end."""
    return re.compile(r"^" + re.escape(marker) + r"[ \t]*(\r?\n|$)", re.M)


def _span(text: str, name: str, where: str) -> tuple[int, int, str]:
    """Where the content of ``name``'s block starts and ends in ``text``, and the file's line ending."""
    starts, ends = list(_line(begin(name)).finditer(text)), list(_line(end(name)).finditer(text))
    expected = f"one block for table {name!r}: a line {begin(name)!r} and after it a line {end(name)!r}"
    if len(starts) != 1 or len(ends) != 1:
        raise StfbenchError(f"{where}: expected {expected}; found {len(starts)} and {len(ends)}")
    if ends[0].start() < starts[0].end():
        raise StfbenchError(f"{where}: expected {expected}; the end line comes first")
    return starts[0].end(), ends[0].start(), starts[0].group(1) or "\n"


def block(text: str, name: str, where: str = "README") -> str:
    """What ``name``'s block of ``text`` holds now."""
    a, b, _ = _span(text, name, where)
    return text[a:b]


def replace(text: str, name: str, content: str, where: str = "README") -> str:
    """``text`` with ``name``'s block holding ``content`` (a blank line before and after it, in the file's
    line ending); the rest of ``text`` unchanged."""
    a, b, eol = _span(text, name, where)
    return text[:a] + eol + eol.join(content.strip("\n").split("\n")) + eol + eol + text[b:]


def refresh(path: Path, name: str, content: str) -> bool:
    """Put ``content`` in ``name``'s block of the file at ``path``, atomically; whether it changed."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise StfbenchError(f"--readme {path}: cannot read it ({e.strerror or e})") from None
    except UnicodeDecodeError as e:
        raise StfbenchError(f"--readme {path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    new = replace(text, name, content, where=str(path))
    if new != text:
        write_bytes_atomic(path, new.encode("utf-8"))
    return new != text
