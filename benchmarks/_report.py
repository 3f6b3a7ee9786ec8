"""What every benchmark script shares: the machine line and appending a section to a report.

Benchmarks are scripts (``python benchmarks/NAME.py``), so this sibling module is imported by
its plain name.
"""

from __future__ import annotations

import time
from pathlib import Path

from uni6d.benchmark import cpu_name  # noqa: F401  (re-exported for the scripts)
from uni6d.files import write_text_atomic


def append_section(path: Path, text: str, title: str = "# Benchmarks") -> None:
    """Append a Markdown section to ``path`` (created with ``title`` if missing), atomically."""
    old = path.read_text() if path.exists() else f"{title}\n\n"
    write_text_atomic(path, old.rstrip("\n") + "\n\n" + text)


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
