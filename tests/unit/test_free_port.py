"""`protocol.local.free_port` hands out ports an outgoing connection can never be given meanwhile
(below the kernel's ephemeral range), that a service can bind, and never the same one twice."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from protocol import local


def test_ports_lie_below_the_ephemeral_range_bind_and_are_not_repeated() -> None:
    low = local._ephemeral_low()
    ports = [local.free_port() for _ in range(300)]
    assert len(set(ports)) == len(ports)
    assert all(local._LOWEST <= p < low for p in ports)
    for port in ports[:20]:  # what the service then does: bind it (the http servers bind 0.0.0.0)
        with socket.socket() as s:
            s.bind(("0.0.0.0", port))
            s.listen()


def test_an_outgoing_connection_is_given_ephemeral_ports_only() -> None:
    """The premise: what a client socket is given comes from the ephemeral range, so it cannot take
    a port free_port handed out."""
    low = local._ephemeral_low()
    with socket.create_server(("127.0.0.1", 0)) as server:
        clients = [socket.create_connection(server.getsockname()) for _ in range(50)]
        try:
            assert all(c.getsockname()[1] >= low for c in clients)
        finally:
            for c in clients:
                c.close()


def test_a_kernel_without_room_below_its_range_falls_back_to_its_own_choice(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fake = tmp_path / "ip_local_port_range"
    fake.write_text("10500\t60999\n")  # less than 1000 ports below the range
    monkeypatch.setattr(local, "_PORT_RANGE", fake)
    port = local.free_port()
    assert port >= 10500
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
