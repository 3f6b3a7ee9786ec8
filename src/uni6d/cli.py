"""Deprecated: :mod:`uni6d.apps.cli` (this path is removed in the next release;
``python -m uni6d`` is the command)."""

import sys

from uni6d._compat import alias_module

if __name__ == "__main__":  # python -m uni6d.cli
    sys.exit(alias_module("uni6d.cli", "uni6d.apps.cli").main())
alias_module(__name__, "uni6d.apps.cli")
