"""What every benchmark script shares: the machine line and appending a section to a report.

Benchmarks are scripts (``python benchmarks/NAME.py``), so this sibling module is imported by
its plain name.
"""

from __future__ import annotations

import datetime as dt
import sys
import time

from uni6d.benchmark import append_section, cpu_name  # noqa: F401  (re-exported for the scripts)


def table_section(
    title: str,
    script: str,
    argv: list[str] | None,
    bullets: list[str],
    columns: list[str],
    align: str,
    rows: list[str],
    write: str | None = None,
) -> str:
    """A dated Markdown section: its command line, ``bullets`` (lines starting with "- "), then a
    table of ``columns`` (``align``: one ``l`` or ``r`` per column) and ``rows``; appended to
    ``write`` when given. Returns the section."""
    command = f"python benchmarks/{script} " + " ".join(sys.argv[1:] if argv is None else argv)
    rule = "|" + "|".join("---:" if a == "r" else "---" for a in align) + "|"
    text = "\n".join(
        [
            f"## {title} ({dt.date.today().isoformat()})",
            "",
            f"- Command: `{command.strip()}`.",
            *bullets,
            "",
            "| " + " | ".join(columns) + " |",
            rule,
            *rows,
            "",
        ]
    )
    if write:
        append_section(write, text)
    return text


def time_calls(fn, items, n_calls: int, warmup: int) -> list[float]:
    """Wall times in ms of ``n_calls`` calls ``fn(item)`` cycling over ``items``, after ``warmup``
    untimed calls (cycling the same way)."""
    for i in range(warmup):
        fn(items[i % len(items)])
    out = []
    for i in range(n_calls):
        item = items[i % len(items)]
        t0 = time.perf_counter()
        fn(item)
        out.append((time.perf_counter() - t0) * 1e3)
    return out
