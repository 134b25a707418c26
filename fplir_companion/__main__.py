"""``python -m fplir_companion`` is the same as ``fplir-companion``."""

import sys

from fplir_companion.cli.main import main

sys.exit(main())
