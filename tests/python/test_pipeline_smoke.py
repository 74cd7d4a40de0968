"""A smoke run of the whole training pipeline (issue: tiny corpus, a few
steps): stage A and stage C losses fall, and the exported model loads in
the C core and reproduces the PyTorch network (float to 1e-4 of the output
scale, int8 within the documented 2 % tolerance)."""
from pathlib import Path

import pytest

from avanim_train import pipeline

needs_data = pytest.mark.skipif(
    not (pipeline.SHARED / "grid-s1" / "video").exists()
    or not (pipeline.DATA / "aam_s1.npz").exists(),
    reason="GRID s1 data or the AAM is not present")


@needs_data
def test_smoke_run(tmp_path: Path):
    assert (pipeline.ROOT / "build" / "avanim_run").exists(), "run make first"
    res = pipeline.smoke(tmp_path)
    a, c = res["stage_a"], res["stage_c"]
    assert a["train"][-1] < a["train"][0]
    assert a["val"][-1] < a["val"][0]
    assert c["train"][-1] < c["train"][0]
    assert res["c_f32_frames"] == res["want_frames"] > 50
    assert res["n_gates"] == 2  # the export carries the gate heads (section GATE)
    scale = max(1.0, res["want_std"])
    assert res["c_f32_max"] <= 1e-4 * scale  # float path, docs/inference.md section 8
    assert res["c_int8_rmse"] <= 0.02 * res["want_std"]
