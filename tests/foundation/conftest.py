import pytest

from resem3d.bus import free_loopback_endpoint


@pytest.fixture
def endpoint():
    """A free loopback endpoint, so tests never meet a running stack or each other."""
    return free_loopback_endpoint()
