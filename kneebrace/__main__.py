"""``python -m kneebrace``: the same command line as the installed ``kneebrace``."""

import sys

from kneebrace.cli import main

__all__: list[str] = []

sys.exit(main())
