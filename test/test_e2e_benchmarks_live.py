"""The live DDS benchmarks in short: one transport case and a few seconds of the 30 Hz soak (make bench runs 10 min)."""

from __future__ import annotations

import math

import pytest

from minebl_tools.benchmarks import live


def test_shm_profile_carries_every_best_effort_frame(domain_id: int, monkeypatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))  # the child processes' and this process's
    r = live.transport_case("shm_profile", "best_effort", 2.0)
    assert r["sent"] == 60
    # The point of the shipped profile: whole frames through shared memory, none lost to UDP fragments.
    assert r["delivered_fraction"] >= 0.95, r
    assert 0.0 < r["p50_ms"] <= r["p99_ms"] < 1000.0


def test_soak_measures_latency_rate_cpu_and_memory(tmp_path, domain_id: int, monkeypatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    r = live.soak(4.0, warmup_s=2.0, frames=20, log_dir=tmp_path)
    logs = {p.name: p.read_text()[-1500:] for p in tmp_path.glob("*.log")}
    # What the soak measures, not how well this machine does today: rates and drops depend on its load
    # (load 23 on 2 cores once ranged 41 of 119 frames); make bench's 10-minute soak holds the targets.
    assert r["frames_sent"] >= 60, r
    assert r["frames_ranged"] > 0 and r["dropped_fraction"] == pytest.approx(1 - r["frames_ranged"] / r["frames_sent"])
    assert r["poses"] > 0 and 0.0 < r["latency_p50_ms"] <= r["latency_p99_ms"], (r, logs)
    # published before it arrives, and after its image was stamped
    assert 0.0 < r["publication_latency_p50_ms"] < r["latency_p50_ms"], r
    assert set(r["cpu_percent"]) == {"detector_node", "ranging_node", "pose_solver_node", "frame feeder", "collector"}
    assert all(v > 0 for v in r["cpu_percent"].values()), r["cpu_percent"]
    assert all(math.isfinite(v) for v in r["memory_growth_pct"].values())
    assert all(c == 0 for c in r["exit_codes"].values()), (r["exit_codes"], logs)
    md = "\n".join(live.markdown({"transport_848x480_30hz": {}, "soak_e2e_30hz": r}))
    assert "ranging_node" in md and "latency" in md


def test_hop_ratios_divide_the_publication_latency_by_the_bare_hop_of_the_same_run() -> None:
    hop = {"p50_ms": 4.0, "p99_ms": 5.0}
    soak = {"publication_latency_p50_ms": 14.0, "publication_latency_p99_ms": 40.0}
    r = live.hop_ratios(hop, soak)
    assert r["publication_latency_p50_over_bare_hop"] == {"target": 3.5, "measured": 3.5}
    assert r["publication_latency_p99_over_bare_hop"] == {"target": 6.0, "measured": 8.0}
