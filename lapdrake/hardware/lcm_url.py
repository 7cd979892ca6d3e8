"""LCM URLs that keep the bus on this host unless a scenario deliberately opens it.

LCM's UDP multicast (`udpm://GROUP:PORT?ttl=N`, and `mpudpm://`) sends every message to every host the
multicast TTL reaches: TTL 0 stays on this host, TTL 1 reaches the whole local network, where anyone
can read the robots' status and, worse, publish commands the drivers obey. So every URL lapdrake takes
(the scenario's `station.lcm_url`, `lapdrake hardware`, the simulated drivers) passes `checked_lcm_url`:

- "" (Drake's default, `udpm://239.241.129.92:20185?ttl=0`), `memq://` (one process), `tcpq://` (a
  client of an LCM TCP server) and `file://` (a log) are used as given;
- a multicast URL without `ttl=` gets `ttl=0` (LCM's own default, now written out);
- a multicast URL with `ttl` > 0 is refused unless the scenario says `station.lcm_open: true` (a key in
  the file, deliberate as `--meshcat-open` is for Meshcat); `make_lcm` then warns on stderr.
"""

from __future__ import annotations

import sys
import urllib.parse

MULTICAST = ("udpm", "mpudpm")
AS_GIVEN = ("memq", "tcpq", "file")


def checked_lcm_url(url: str, open_to_network: bool = False) -> str:
    """The URL to give DrakeLcm: `ttl=0` added to a multicast URL that has none. Raises ValueError (naming
    what was expected) for an unknown provider, a bad ttl, or a ttl > 0 without `open_to_network`."""
    if url == "":
        return url
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in MULTICAST + AS_GIVEN:
        raise ValueError(f"{url!r} is not an LCM URL: expected '', memq://, udpm://GROUP:PORT[?ttl=0], "
                         f"mpudpm://, tcpq:// or file://")
    if scheme in AS_GIVEN:
        return url
    address, _, query = rest.partition("?")
    options = urllib.parse.parse_qsl(query, keep_blank_values=True)
    ttls = [value for key, value in options if key == "ttl"]
    if len(ttls) > 1:
        raise ValueError(f"{url!r} gives ttl {len(ttls)} times")
    if not ttls:
        return f"{scheme}://{address}?{urllib.parse.urlencode([*options, ('ttl', '0')])}"
    if not ttls[0].isdigit() or int(ttls[0]) > 255:
        raise ValueError(f"{url!r}: ttl must be an integer in [0, 255], got {ttls[0]!r}")
    if int(ttls[0]) > 0 and not open_to_network:
        raise ValueError(f"{url!r}: ttl {ttls[0]} sends the robots' commands and status beyond this host; "
                         "use ttl=0, or open it deliberately (`station.lcm_open: true`)")
    return url


def leaves_host(url: str) -> bool:
    """Whether a checked URL's multicast reaches other hosts (ttl > 0)."""
    scheme, _, rest = url.partition("://")
    if scheme not in MULTICAST:
        return False
    ttls = [v for k, v in urllib.parse.parse_qsl(rest.partition("?")[2]) if k == "ttl"]
    return bool(ttls) and ttls[0].isdigit() and int(ttls[0]) > 0


def make_lcm(url: str, open_to_network: bool = False):
    """A DrakeLcm on `checked_lcm_url(url, open_to_network)`; warns on stderr when it leaves the host."""
    from pydrake.lcm import DrakeLcm

    url = checked_lcm_url(url, open_to_network)
    if leaves_host(url):
        print(f"warning: LCM multicast {url} leaves this host: anyone on the network can read the robots' "
              "status and publish commands (station.lcm_open)", file=sys.stderr)
    return DrakeLcm(url) if url else DrakeLcm()


# What a shell inside `unshare -n` runs first so that LCM's UDP multicast works there and nowhere else:
# the namespace's own loopback up, multicast routed to it (tests and benchmarks of two processes).
PRIVATE_LOOPBACK_MULTICAST = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"


def in_private_network(script: str) -> list[str]:
    """The argv that runs the shell `script` in a new network namespace whose only network is its own
    loopback with multicast routed to it: UDP multicast LCM between processes, never on a real network."""
    return ["unshare", "-n", "sh", "-c", f"{PRIVATE_LOOPBACK_MULTICAST} && {script}"]
