"""``python -m fplir_companion`` is the same as ``fplir-companion``."""

import sys

from fplir_companion.cli import main

sys.exit(main())
