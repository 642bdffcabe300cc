"""Spine test hygiene: no probe process outlives its test, pass or fail."""

import pytest

from tests.conftest import stop
from tests.spine._bus import STARTED


@pytest.fixture(autouse=True)
def _stop_probes():
    yield
    while STARTED:
        stop(STARTED.pop())
