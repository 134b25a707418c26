"""Command-line value types: a bad value is one argparse error line naming the option."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def positive(unit: str = "") -> Callable[[str], float]:
    """An argparse ``type`` accepting a finite number > 0; ``unit`` goes in the error text."""
    suffix = f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not math.isfinite(v) or v <= 0.0:
            raise argparse.ArgumentTypeError(f"must be a finite number > 0{suffix}, got {text!r}")
        return v

    return parse
