"""Which process owns a UDP source address: the check that only the unit under test drives the plant.

Linux only: the source port's socket inode comes from ``/proc/net/udp`` (``udp6``), and the socket is the
controller's when one of the fds of the controller process or one of its descendants (``/proc/PID/fd``)
points at that inode. Elsewhere the check cannot be made and says so (``None``).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

__all__ = ["process_tree", "socket_drops", "socket_inodes", "udp_drops", "udp_port_owned_by"]


def _udp_rows() -> Iterator[list[str]]:
    """The columns of every socket row of /proc/net/udp and udp6 (none where /proc cannot be read)."""
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) >= 13:
                yield cols


def _udp_inodes(port: int) -> set[str]:
    return {cols[9] for cols in _udp_rows() if int(cols[1].rsplit(":", 1)[1], 16) == port}


def process_tree(pid: int) -> set[int]:
    """``pid`` and all of its descendants (from each process's parent in /proc/*/stat)."""
    children: dict[int, list[int]] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            stat = Path(entry.path, "stat").read_text()
        except OSError:
            continue
        # the command name may hold spaces and parentheses: the fields after the last ')' are fixed
        fields = stat.rsplit(")", 1)[-1].split()
        if len(fields) > 1:
            children.setdefault(int(fields[1]), []).append(int(entry.name))
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        if p not in out:
            out.add(p)
            todo.extend(children.get(p, ()))
    return out


def socket_inodes(pid: int) -> set[str]:
    """The socket inodes of ``pid``'s open fds."""
    out: set[str] = set()
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return out
    for fd in fds:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(target[8:-1])
    return out


def udp_port_owned_by(port: int, pid: int) -> bool | None:
    """True when local UDP ``port`` is a socket of ``pid`` or a descendant; None when /proc cannot tell."""
    if not os.path.exists("/proc/net/udp"):
        return None
    inodes = _udp_inodes(port)
    if not inodes:
        return False
    return any(inodes & socket_inodes(p) for p in process_tree(pid))


def udp_drops(port: int, remote_port: int | None = None) -> int | None:
    """Datagrams the kernel dropped on the sockets bound to local UDP ``port`` (a full receive buffer:
    a flood), from the ``drops`` column of /proc/net/udp (``udp6``); None when /proc cannot tell.

    With ``remote_port``: only the socket connected to that port (a pinned endpoint's, see
    :mod:`hil.links.udp`: its drops are the peer's datagrams lost), or, when no socket on ``port`` is
    connected to it, the unconnected ones (an endpoint that was never pinned)."""
    if not os.path.exists("/proc/net/udp"):
        return None
    connected = unconnected = 0
    found = False
    for cols in _udp_rows():
        if int(cols[1].rsplit(":", 1)[1], 16) != port:
            continue
        rport = int(cols[2].rsplit(":", 1)[1], 16)
        if remote_port is None or rport == 0:
            unconnected += int(cols[12])
        elif rport == remote_port:
            connected += int(cols[12])
            found = True
    return connected if found else unconnected


def socket_drops(inode: int) -> int | None:
    """Datagrams the kernel dropped on the UDP socket with ``inode`` (/proc/net/udp, ``udp6``); None
    when /proc cannot tell or the socket is not there."""
    for cols in _udp_rows():
        if cols[9] == str(inode):
            return int(cols[12])
    return None
