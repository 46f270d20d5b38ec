"""End to end: the four nodes as separate processes over DDS on the default simulator scenario."""

from __future__ import annotations

import numpy as np
from simdata import gate

from minebl_ros.launch.live import run_live
from minebl_ros.launch.pipeline import Pipeline, ros_env

NEEDED = 50


def test_pipeline_localizes_on_default_scenario(tmp_path, domain_id: int) -> None:
    pipe = Pipeline(env=ros_env(domain_id), log_dir=tmp_path)
    # Bounded: generous for a loaded 2-core machine; stops as soon as enough poses are paired.
    run = run_live(pipe, 120.0, domain_id=domain_id, stop_when=lambda c: len(c.errors()[0]) >= NEEDED)
    logs = {p.name: p.read_text()[-2000:] for p in tmp_path.glob("*.log")}
    assert len(run.errors) >= NEEDED, f"only {len(run.errors)} poses paired with ground truth; logs: {logs}"
    # The default scenario live over DDS, as make bench's live_pipeline_dds measured it (README).
    limit = gate("live_pipeline_dds", "median_error_m")
    print(f"median error {np.median(run.errors) * 1e3:.2f} mm (gate {limit * 1e3:.1f} mm)")
    assert np.median(run.errors) < limit, f"median error {np.median(run.errors) * 1e3:.2f} mm > {limit * 1e3:.1f}"
    assert np.median(run.yaw_errors) < np.radians(5.0)
    # Latency split at the image's publication (make demo prints both): each part positive, per pose.
    assert run.pipeline_latencies.size >= NEEDED // 2, run.pipeline_latencies.size
    assert np.all(run.pipeline_latencies > 0) and np.all(run.camera_latencies > 0)
    # The covariance is not overconfident: normalised squared position errors average below 3 per axis.
    assert np.mean(run.nees) / 3.0 < 3.0
    # Clean SIGINT shutdown: every node exits 0 (no traceback path).
    assert all(c == 0 for c in run.exit_codes.values()), f"exit codes {run.exit_codes}; logs: {logs}"
    assert not any("Traceback" in text for text in logs.values()), logs
