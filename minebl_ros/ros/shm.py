"""Removal of the shared-memory segments that Fast DDS leaves behind when a process is killed.

Every Fast DDS participant with the shared-memory transport (``params/fastdds_localhost.xml``)
creates segments ``/dev/shm/fastrtps_<id>`` (32 MB each for the image writers) and holds a
``flock`` on their companion ``fastrtps_<id>_el`` for as long as it lives. A process that exits
normally removes them; one killed by SIGKILL (or the OOM killer) cannot, and tmpfs keeps the
memory until someone deletes the files. A supervisor that restarts killed nodes for hours would
fill the RAM this way, so it calls :func:`remove_stale_segments` after every abnormal exit.
A segment is stale when its lock file can be locked exclusively (no living owner) and it is
older than ``min_age_s`` (a participant creating one right now has not locked it yet).
"""

from __future__ import annotations

import fcntl
import os
import re
import time
from pathlib import Path
from typing import NamedTuple

SHM_DIR = Path("/dev/shm")
SEGMENT = re.compile(r"fastrtps_[0-9a-f]{16}_el")


class Cleanup(NamedTuple):
    """Segments removed and the bytes they held."""

    segments: int
    bytes: int


def remove_stale_segments(directory: Path = SHM_DIR, min_age_s: float = 10.0) -> Cleanup:
    """Delete the segments (and lock files) of Fast DDS participants that no longer exist."""
    removed = freed = 0
    try:
        names = os.listdir(directory)
    except OSError:
        return Cleanup(0, 0)
    now = time.time()
    for name in names:
        if not SEGMENT.fullmatch(name):
            continue
        lock = directory / name
        segment = directory / name[: -len("_el")]
        try:
            if now - lock.stat().st_mtime < min_age_s:
                continue
            fd = os.open(lock, os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue  # a living participant holds it
        try:
            try:
                size = segment.stat().st_size
                segment.unlink()
                removed, freed = removed + 1, freed + size
            except FileNotFoundError:
                pass
            lock.unlink(missing_ok=True)
        except OSError:
            pass
        finally:
            os.close(fd)
    return Cleanup(removed, freed)
