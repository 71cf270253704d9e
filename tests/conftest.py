import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="session")
def simulator():
    """Skip nothing silently: a missing renderer fails the simulator tests with the fix."""
    from imanip.doctor import ensure_simulator

    ensure_simulator()
    return True
