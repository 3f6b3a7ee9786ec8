"""The back-ends of the ``uni6d`` command: :mod:`.cli` (the command), :mod:`.demo` (``uni6d
demo``), :mod:`.geometry_demo` (the geometry-only demo), :mod:`.predict` (``uni6d predict``),
:mod:`.streams` (``uni6d live``), :mod:`.benchmark` (``uni6d benchmark`` and the benchmark
scripts' report helpers)."""
