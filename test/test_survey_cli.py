"""`minebl survey` on the bundled tunnel bag: a map file --params accepts, old anchors unchanged, one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from minebl_ros import cli
from minebl_ros.core.anchors import AnchorMap
from minebl_ros.resources import params_dir

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT / "bags" / "tunnel"


def test_survey_writes_an_extended_map(tmp_path, capsys) -> None:
    out = tmp_path / "new_map.yaml"
    anchors = params_dir() / "anchors_tunnel.yaml"
    assert cli.main(["survey", str(BAG), "--params", str(anchors), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "frames with a pose" in printed and "new balls" in printed and f"wrote {out}" in printed
    old = yaml.safe_load(anchors.read_text())["/**"]["ros__parameters"]
    new = yaml.safe_load(out.read_text())["/**"]["ros__parameters"]
    amap = AnchorMap.from_flat(new["anchor_ids"], new["anchor_positions"], new["anchor_radius"])
    n = len(old["anchor_ids"])
    assert list(amap.ids[:n]) == old["anchor_ids"]
    assert np.allclose(amap.positions[:n].ravel(), old["anchor_positions"], atol=5e-5)
    assert all(i.startswith("S") for i in amap.ids[n:])
    # The bag's wall lamp at (5, 2.5, 1.9) is a distractor, not an anchor.
    d = np.asarray(new.get("distractor_positions", []), dtype=float).reshape(-1, 3)
    assert len(d) and np.min(np.linalg.norm(d - [5.0, 2.5, 1.9], axis=1)) < 0.2
    assert np.min(np.linalg.norm(amap.positions - [5.0, 2.5, 1.9], axis=1)) > 0.2


def test_survey_failures_are_one_line(tmp_path, capsys) -> None:
    out = str(tmp_path / "m.yaml")
    anchors = str(params_dir() / "anchors_tunnel.yaml")
    assert cli.main(["survey", str(tmp_path / "nope"), "--params", anchors, "--out", out]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not exist" in err and "Traceback" not in err
    assert cli.main(["survey", str(BAG), "--params", str(tmp_path / "x.yaml"), "--out", out]) == 1
    assert "parameter file" in capsys.readouterr().err
    empty = tmp_path / "empty.yaml"
    empty.write_text("/**:\n  ros__parameters:\n    max_depth: 10.0\n")
    assert cli.main(["survey", str(BAG), "--params", str(empty), "--out", out]) == 1
    assert "no anchor_ids" in capsys.readouterr().err
    assert cli.main(["survey", str(BAG), "--params", anchors, "--out", out, "--max-sigma", "-1"]) == 1
    assert "max_sigma" in capsys.readouterr().err


def test_camera_from_base_inverts_compose_base_pose() -> None:
    from minebl_ros.core.pose import compose_base_pose, rotvec_to_matrix
    from minebl_ros.core.transforms import Transform
    from minebl_ros.survey_cli import camera_from_base

    rng = np.random.default_rng(2)
    cam = Transform(rotvec_to_matrix(rng.normal(size=3)), rng.normal(size=3))
    cib = Transform(rotvec_to_matrix(rng.normal(size=3)), np.array([0.2, 0.0, 0.5]))
    A = rng.normal(size=(6, 6))
    P = A @ A.T * 1e-4
    base, Pb = compose_base_pose(cam, cib, P)
    cam2, P2 = camera_from_base(base, Pb, cib)
    assert np.allclose(cam2.translation, cam.translation) and np.allclose(cam2.rotation, cam.rotation)
    assert np.allclose(P2, P, atol=1e-12)


def test_survey_needs_bags_or_live(tmp_path, capsys) -> None:
    anchors = str(params_dir() / "anchors_tunnel.yaml")
    assert cli.main(["survey", "--params", anchors, "--out", str(tmp_path / "m.yaml")]) == 1
    assert "give bags or --live" in capsys.readouterr().err
