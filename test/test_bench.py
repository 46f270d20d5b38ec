"""`make bench BENCH_ARGS="--only SECTION"`: one section measured again into an existing bench/results.json."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from minebl_tools import bench

ROOT = Path(__file__).resolve().parents[1]


def test_rerun_replaces_one_section_and_records_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "bench").mkdir()
    shutil.copy(ROOT / "bench" / "results.json", tmp_path / "bench" / "results.json")
    before = json.loads((tmp_path / "bench" / "results.json").read_text())
    fresh = {**before["ranging_denoise"], "marker": 1}
    monkeypatch.setitem(bench.RERUNNABLE, "ranging_denoise", lambda: fresh)
    assert bench.rerun(tmp_path, "ranging_denoise") == 0
    after = json.loads((tmp_path / "bench" / "results.json").read_text())
    assert after["ranging_denoise"] == fresh
    assert {k: v for k, v in after.items() if k not in ("ranging_denoise", "meta")} == {
        k: v for k, v in before.items() if k not in ("ranging_denoise", "meta")
    }
    assert after["meta"]["date"] == before["meta"]["date"]
    rec = after["meta"]["reruns"]["ranging_denoise"]
    assert rec["command"] == "make bench BENCH_ARGS='--only ranging_denoise'"
    md = (tmp_path / "BENCHMARKS.md").read_text()
    assert "Measured again alone since: `ranging_denoise`" in md.split("## ")[0]


def test_rerun_refuses_unknown_sections_and_missing_results(tmp_path: Path) -> None:
    with pytest.raises(bench.BenchError, match="'pose_method_tunnel'"):
        bench.rerun(tmp_path, "pose_method_tunnel")
    with pytest.raises(bench.BenchError, match="does not exist"):
        bench.rerun(tmp_path, "detection_heldout")


def test_cli_names_every_rerunnable_section() -> None:
    text = next(a.help for a in bench.build_parser()._actions if "--only" in a.option_strings)
    assert all(k in text for k in bench.RERUNNABLE)
