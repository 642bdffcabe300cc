"""One RIR cache for the acoustic tests that render shipped scenarios (one_intruder and two_arrays
share the room and array1's placement, so its grids are computed once per session)."""

import os

import pytest


@pytest.fixture(scope="session")
def scenario_rir_cache(tmp_path_factory):
    old = os.environ.get("DPS_CACHE_DIR")
    os.environ["DPS_CACHE_DIR"] = str(tmp_path_factory.mktemp("rir_cache"))
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("DPS_CACHE_DIR", None)
        else:
            os.environ["DPS_CACHE_DIR"] = old
