import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="session")
def simulator():
    """Skip nothing silently: a missing renderer fails the simulator tests with the fix."""
    from imanip.doctor import ensure_simulator

    ensure_simulator()
    # SAPIEN drops its render context with the last rendering environment, and the next
    # one pays ~10 s to build it again: hold one for the whole test session.
    import sapien

    keep_alive = sapien.render.RenderSystem("cuda" if _cuda() else "cpu")
    yield True
    del keep_alive


def _cuda() -> bool:
    import torch

    return torch.cuda.is_available()
