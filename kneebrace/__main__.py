import sys

from kneebrace.cli import main

sys.exit(main())
