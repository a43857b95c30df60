"""``python -m ftoc.cli``."""

import sys

from ftoc.cli import main

sys.exit(main())
