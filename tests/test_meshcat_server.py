"""Meshcat listens on localhost unless opened deliberately (an unauthenticated page drives it)."""

import socket

from lapdrake.meshcat_server import start_meshcat


def _listening_addresses(port: int) -> set[str]:
    """Addresses listening on `port`, from /proc/net/tcp and tcp6 (state 0A = LISTEN)."""
    found = set()
    for table, family in (("/proc/net/tcp", socket.AF_INET), ("/proc/net/tcp6", socket.AF_INET6)):
        try:
            lines = open(table).readlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:
                raw = bytes.fromhex(address)
                # /proc prints each 32-bit word in host (little-endian) order.
                raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
                found.add(socket.inet_ntop(family, raw))
    return found


ANY = {"0.0.0.0", "::"}


def test_meshcat_binds_to_localhost_by_default():
    meshcat = start_meshcat()
    addresses = _listening_addresses(meshcat.port())
    assert addresses and addresses <= {"127.0.0.1", "::1"}
    assert meshcat.web_url().startswith("http://localhost:")


def test_opening_meshcat_to_the_network_is_deliberate_and_warned(capsys):
    meshcat = start_meshcat(open_to_network=True)
    assert _listening_addresses(meshcat.port()) & ANY
    assert "all network interfaces" in capsys.readouterr().err
