"""Domain id leases: exclusive per id across processes, freed when the holder dies, clear of bound ports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from minebl_ros.ros import domains

READ_BOUND = domains.bound_domains
"""The real port scan (the fixture below stands in for it, so ports bound by other runs do not matter)."""


@pytest.fixture(autouse=True)
def own_lock_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A lock directory of this test's own, so the session's real leases are not touched."""
    d = tmp_path / "locks"
    monkeypatch.setenv("MINEBL_DOMAIN_LOCK_DIR", str(d))
    monkeypatch.setattr(domains, "bound_domains", lambda *a: set())
    return d


def _hold_in_child(domain: int) -> subprocess.Popen:
    code = (
        "import sys; from minebl_ros.ros import domains; "
        f"lease = domains.lease({domain}); print('held', flush=True); sys.stdin.read()"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_leases_are_distinct_and_released() -> None:
    a, b = domains.lease(), domains.lease()
    assert a.id != b.id and all(0 <= d <= domains.MAX_ID for d in (a.id, b.id))
    assert a.id == domains.PREFERRED.start
    with pytest.raises(domains.DomainError, match=f"{a.id} is leased by another run"):
        domains.lease(a.id)
    a.release()
    again = domains.lease(a.id)
    assert again.id == a.id
    assert domains.lease(exclude=[a.id, b.id, domains.PREFERRED.start + 2]).id == domains.PREFERRED.start + 3


def test_a_lease_held_by_another_process_is_skipped_and_freed_when_it_is_killed() -> None:
    first = domains.PREFERRED.start
    proc = _hold_in_child(first)
    try:
        assert domains.lease().id != first
        with pytest.raises(domains.DomainError, match=f"pid {proc.pid}"):
            domains.lease(first)
    finally:
        proc.kill()
        proc.wait()
    # The kernel drops a dead holder's flock: a SIGKILLed run leaks no id.
    assert domains.lease(first).id == first


def test_ids_whose_dds_ports_are_bound_are_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    first = domains.PREFERRED.start
    monkeypatch.setattr(domains, "bound_domains", lambda *a: {first, first + 1})
    assert domains.lease().id == first + 2


def test_bound_domains_reads_proc_net_udp(tmp_path: Path) -> None:
    # 7400 + 250 * 5 + 10 = 8660 (domain 5, participant 0), 0x21D4; 53 is DNS, in no domain.
    f = tmp_path / "udp"
    f.write_text(
        "  sl  local_address rem_address   st\n"
        "   0: 0100007F:21D4 00000000:0000 07\n"
        "   1: 00000000:0035 00000000:0000 07\n"
        "   2: garbage\n"
    )
    assert READ_BOUND([str(f), str(tmp_path / "missing")]) == {5}


def test_out_of_range_ids_are_refused() -> None:
    with pytest.raises(domains.DomainError, match="outside 0-101"):
        domains.lease(142)


def test_cli_runs_the_command_in_a_leased_domain() -> None:
    cmd = [sys.executable, "-m", "minebl_ros.ros.domains", "--", sys.executable, "-c"]
    out = subprocess.run(
        [*cmd, "import os; print(os.environ['ROS_DOMAIN_ID'])"], capture_output=True, text=True, check=True
    )
    leased = int(out.stdout)
    assert 0 <= leased <= domains.MAX_ID and f"ROS_DOMAIN_ID={leased}" in out.stderr
    bad = subprocess.run([*cmd[:3], "--id", "142", "--", "true"], capture_output=True, text=True)
    assert bad.returncode == 1 and bad.stderr.strip().endswith("is outside 0-101")
