"""Meshcat bound to this machine only, unless the user opens it deliberately.

Drake's `StartMeshcat()` listens on every interface (`*`) while printing a localhost URL; the page is
unauthenticated and drives the visualiser, so anyone on the network could watch or alter a session.
`start_meshcat` binds to `localhost` by default; `open_to_network=True` (the apps' `--meshcat-open`)
listens on all interfaces and says so on stderr.
"""

from __future__ import annotations

import sys


def start_meshcat(open_to_network: bool = False, port: int | None = None):
    from pydrake.geometry import Meshcat, MeshcatParams

    params = MeshcatParams()
    params.host = "*" if open_to_network else "localhost"
    params.port = port
    meshcat = Meshcat(params)
    if open_to_network:
        print(f"warning: Meshcat listens on all network interfaces (port {meshcat.port()}), without "
              "authentication: anyone who can reach this machine can watch and drive it", file=sys.stderr)
    return meshcat
