"""Stale Fast DDS shared-memory segments are removed; living ones and fresh ones are kept."""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

from minebl_ros.ros.shm import remove_stale_segments


def _segment(d: Path, ident: str, size: int, age_s: float) -> Path:
    seg, lock = d / f"fastrtps_{ident}", d / f"fastrtps_{ident}_el"
    seg.write_bytes(b"\0" * size)
    lock.write_bytes(b"")
    old = time.time() - age_s
    for p in (seg, lock):
        os.utime(p, (old, old))
    return lock


def test_only_unlocked_old_segments_are_removed(tmp_path: Path) -> None:
    _segment(tmp_path, "00000000000000aa", 1000, 60.0)  # owner killed
    live = _segment(tmp_path, "00000000000000bb", 2000, 60.0)  # owner alive: holds the lock
    _segment(tmp_path, "00000000000000cc", 3000, 1.0)  # just created, not locked yet
    (tmp_path / "fastrtps_port7411").write_bytes(b"x")  # port channel: shared, never removed
    fd = os.open(live, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_SH)
    try:
        got = remove_stale_segments(tmp_path, min_age_s=10.0)
    finally:
        os.close(fd)
    assert got.segments == 1 and got.bytes == 1000
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == [
        "fastrtps_00000000000000bb",
        "fastrtps_00000000000000bb_el",
        "fastrtps_00000000000000cc",
        "fastrtps_00000000000000cc_el",
        "fastrtps_port7411",
    ]


def test_missing_directory_is_not_an_error(tmp_path: Path) -> None:
    assert remove_stale_segments(tmp_path / "absent") == (0, 0)
