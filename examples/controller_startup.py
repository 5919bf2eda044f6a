"""Time a controller process from its spawn to its first HEARTBEAT (its start-up: imports, law, tables).

    python examples/controller_startup.py hybrid-explicit [--repeat 5]

Binds a UDP socket on 127.0.0.1, starts ``python -m controllers.node --controller NAME`` pointed at it,
and waits for the first datagram (the controller sends HEARTBEATs once it is ready). Prints the wall
time of each start and the median.
"""

from __future__ import annotations

import argparse
import socket
import statistics
import subprocess
import sys
import time


def startup_s(name: str, timeout_s: float = 120.0) -> float:
    """Wall seconds from spawning controller ``name`` to its first datagram on our socket."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(timeout_s)
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "controllers.node", "--controller", name,
             "--mavlink", f"udp:127.0.0.1:{s.getsockname()[1]}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            s.recv(1024)
            return time.monotonic() - t0
        finally:
            proc.terminate()
            proc.wait(10)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("controller", choices=("baseline", "hybrid-online", "hybrid-explicit"))
    p.add_argument("--repeat", type=int, default=5)
    args = p.parse_args()
    times = [startup_s(args.controller) for _ in range(args.repeat)]
    sys.stdout.write(" ".join(f"{t:.2f}" for t in times) + f"  median {statistics.median(times):.2f} s\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
