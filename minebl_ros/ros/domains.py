"""ROS domain ids leased per run, so runs sharing a machine (CI jobs, parallel test sessions) never cross.

A lease is an exclusive ``fcntl.flock`` on ``<shared temp dir>/minebl_ros_domains/<id>.lock``, held
for as long as the lease's file stays open: the kernel releases it when the holder exits, even by
SIGKILL, so a crashed run never leaks an id. An id is only leased when, besides the lock, no UDP port
of its range is bound on this machine (Fast DDS binds 7400 + 250 id + 10 + 2 participant and nearby:
a process with a fixed ROS_DOMAIN_ID that takes no lease still shows up there).

Ids come from 0-101 (ROS 2's range that stays clear of Linux's ephemeral ports), scanned from
``PREFERRED`` first: away from the small ids people set by hand and the fixed 42-44 of older
Makefiles.

``python -m minebl_ros.ros.domains [--id N] -- CMD ...`` runs CMD with ROS_DOMAIN_ID set to a leased
id (the lock stays with that process until it exits); ``make demo`` and ``make bench`` use it.
"""

from __future__ import annotations

import argparse
import errno
import fcntl
import os
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from minebl_ros.core.errors import MineblError

MAX_ID = 101
"""Highest domain id leased (ROS 2: 0-101 on Linux, above that ports meet the ephemeral range)."""
PREFERRED = range(60, MAX_ID + 1)
"""Scanned first; then 0-59."""
PORT_BASE, DOMAIN_GAIN = 7400, 250
"""RTPS port mapping: domain d owns UDP ports PORT_BASE + DOMAIN_GAIN * d ... + DOMAIN_GAIN - 1."""


class DomainError(MineblError, RuntimeError):
    """No domain id could be leased (all taken, or a requested one is in use)."""


def lock_dir() -> Path:
    """Shared by every user of the machine's temp dir (MINEBL_DOMAIN_LOCK_DIR overrides)."""
    d = Path(os.environ.get("MINEBL_DOMAIN_LOCK_DIR") or Path(tempfile.gettempdir()) / "minebl_ros_domains")
    d.mkdir(parents=True, exist_ok=True)
    return d


def bound_domains(proc_net: Iterable[str] = ("/proc/net/udp", "/proc/net/udp6")) -> set[int]:
    """Domain ids (0-MAX_ID) with a bound UDP port in their RTPS range on this machine."""
    out: set[int] = set()
    for path in proc_net:
        try:
            lines = Path(path).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            try:
                port = int(line.split()[1].rsplit(":", 1)[1], 16)
            except (IndexError, ValueError):
                continue
            d = (port - PORT_BASE) // DOMAIN_GAIN
            if port >= PORT_BASE and d <= MAX_ID:
                out.add(d)
    return out


@dataclass
class DomainLease:
    """One leased domain id; release() (or the end of the process) frees it."""

    id: int
    path: Path
    _fd: int | None = field(default=None, repr=False)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    @property
    def fd(self) -> int | None:
        return self._fd

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _try_lock(domain: int) -> DomainLease | None:
    path = lock_dir() / f"{domain}.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        os.close(fd)
        if e.errno in (errno.EWOULDBLOCK, errno.EACCES):
            return None
        raise
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return DomainLease(domain, path, fd)


def holder(domain: int) -> str:
    """Who holds a domain's lock (the pid it wrote), for error messages."""
    try:
        return (lock_dir() / f"{domain}.lock").read_text().strip() or "?"
    except OSError:
        return "?"


def lease(domain: int | None = None, exclude: Iterable[int] = ()) -> DomainLease:
    """Lease ``domain`` (DomainError if another run holds it or its ports are bound), or else the
    first free id of PREFERRED then 0-59, skipping ``exclude``."""
    if domain is not None:
        if not 0 <= domain <= MAX_ID:
            raise DomainError(f"ROS domain id {domain} is outside 0-{MAX_ID}")
        got = _try_lock(domain)
        if got is None:
            raise DomainError(f"ROS domain id {domain} is leased by another run (pid {holder(domain)})")
        return got
    skip = set(exclude)
    bound = bound_domains()
    for d in [*PREFERRED, *range(PREFERRED.start)]:
        if d in skip or d in bound:
            continue
        got = _try_lock(d)
        if got is None:
            continue
        if d in bound_domains():  # bound between the scan and the lock: someone without a lease
            got.release()
            continue
        return got
    raise DomainError(f"every ROS domain id 0-{MAX_ID} is in use on this machine ({lock_dir()})")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m minebl_ros.ros.domains", description=__doc__.split("\n\n")[0])
    p.add_argument("--id", default="auto", help="a domain id to lease, or 'auto' (default) for a free one")
    p.add_argument("cmd", nargs=argparse.REMAINDER, help="-- COMMAND ARGS...")
    args = p.parse_args(argv)
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    if not cmd:
        p.error("no command given")
    try:
        got = lease(None if args.id == "auto" else int(args.id))
    except (DomainError, ValueError) as e:
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 1
    os.set_inheritable(got.fd, True)  # the lock lives as long as the command (flock follows the open file)
    print(f"ROS_DOMAIN_ID={got.id} (leased, {got.path})", file=sys.stderr, flush=True)
    os.execvpe(cmd[0], cmd, {**os.environ, "ROS_DOMAIN_ID": str(got.id)})
    return 1  # not reached


if __name__ == "__main__":
    raise SystemExit(main())
