#!/usr/bin/env python3
"""Container health check: exit 0 if every target answers, 1 otherwise.

A target is an HTTP URL (must answer 200, e.g. a service's /metrics) or HOST:PORT (must accept a
TCP connection, e.g. the router). Standard library only: it runs in every image built here.
"""

import socket
import sys
import urllib.request


def healthy(target: str) -> bool:
    """Return whether one target answers within three seconds."""
    try:
        if target.startswith(("http://", "https://")):
            with urllib.request.urlopen(target, timeout=3) as response:
                return response.status == 200
        host, port = target.rsplit(":", 1)
        socket.create_connection((host, int(port)), timeout=3).close()
        return True
    except (OSError, ValueError) as err:
        print(f"{target}: {err}", file=sys.stderr)
        return False


if __name__ == "__main__":
    sys.exit(0 if sys.argv[1:] and all(healthy(t) for t in sys.argv[1:]) else 1)
