"""``python -m uni6d ...`` is the ``uni6d`` command."""

import sys

from uni6d.apps.cli import main

sys.exit(main())
