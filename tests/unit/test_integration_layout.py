"""The integration suite's parallel layout names real modules (a renamed test file would
otherwise silently leave the paced group and run beside the others)."""

from __future__ import annotations

from pathlib import Path

from tests.integration.conftest import LONGEST_FIRST, PACED, PACED_TESTS

INTEGRATION = Path(__file__).parents[1] / "integration"


def test_every_module_the_layout_names_exists() -> None:
    missing = [name for name in LONGEST_FIRST if not (INTEGRATION / name).is_file()]
    assert missing == []


def test_the_paced_modules_lead_the_order() -> None:
    assert LONGEST_FIRST[: len(PACED)] == PACED
    assert len(set(LONGEST_FIRST)) == len(LONGEST_FIRST)


def test_every_paced_test_exists() -> None:
    text = "".join(p.read_text(encoding="utf-8") for p in INTEGRATION.glob("test_*.py"))
    assert all(f"def {name}(" in text for name in PACED_TESTS)
