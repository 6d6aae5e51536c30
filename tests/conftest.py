"""Suite-wide hooks."""
from __future__ import annotations

import pytest

from support.firmware import require_firmware


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Tests marked ``firmware`` need the AVR build: built once here, or all skipped from this one
    place with one reason (a single line in the ``-ra`` summary)."""
    if item.get_closest_marker("firmware") is not None:
        require_firmware()
