"""The training entry point: recipe defaults and refused settings (needs the optional torch extra)."""

from __future__ import annotations

import pytest

pytest.importorskip("torch")

from minebl_tools.training.train import TrainConfig, TrainError, main  # noqa: E402


def test_recipe_defaults_and_bad_settings() -> None:
    d = TrainConfig()
    assert d.width == 24 and d.negative_weight == 4.0 and d.iterations == 14000 and d.threads == 1
    assert d.adjacent == 0.0 and d.reorganize and d.histogram_matching
    with pytest.raises(TrainError, match="width"):
        main(["--width", "0", "--render-only"])
    with pytest.raises(TrainError, match="negative_weight"):
        main(["--negative-weight", "-1", "--render-only"])
    with pytest.raises(TrainError, match="adjacent"):
        main(["--adjacent", "1.5", "--render-only"])
