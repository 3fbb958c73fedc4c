import socket

import pytest


@pytest.fixture
def endpoint():
    """A free loopback endpoint, so tests never meet a running stack or each other."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp/127.0.0.1:{port}"
