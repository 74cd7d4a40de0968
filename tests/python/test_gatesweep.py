"""gatesweep applies a gate setting to the network's traces exactly as the
core does: a random two-head model, a setting written into its file
(near-closure, ramps, level gate), the C core against gatesweep.apply on
the float reference's traces; and the rule of natural_motion_rule.txt."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from avanim_train import gatesweep as GS
from avanim_train import reference as R
from avanim_train.avm import Levl, read_avm, write_avm
from avanim_train.randmodel import random_model, training_like_signal


def _trace(model, x):
    off = dataclasses.replace(model, gates=dataclasses.replace(model.gates, lo=np.float32([0.99999] * 2),
                                                               hi=np.float32([1.0] * 2)), level=None)
    fr = R.run(off, x, dtype=np.float64)
    conf = model.conf
    n_frames = (len(fr.time_s) - 1 + conf.k_vb // 2) * conf.stride + conf.right + 1
    stream, _ = R.model_rate_signal(conf, x, conf.sample_rate, max((n_frames - 1) * conf.hop + conf.frame_len // 2,
                                                                   len(x)))
    table, offset = R.frame_table(off, stream, n_frames, np.float32)
    tr = {"poses": model.gates.poses.astype(np.float64), "reach": (conf.k_vb // 2) * conf.stride + conf.right,
          "stride": conf.stride}
    rec = {"aam": fr.aam, "logits": fr.gate_logits, "e": R.level_levels(model, table[offset:, 0])}
    return tr, rec


@pytest.mark.parametrize("setting", [
    GS.Setting(None, (0.3, 0.7), (0.2, 0.6), None),
    GS.Setting((0.2, 0.5), (0.4, 0.8), (0.3, 0.7), (3, 1.0, 4.0)),
])
def test_apply_is_what_the_core_computes(setting, tmp_path) -> None:
    import avanim

    m = dataclasses.replace(random_model(12, 12, 20, n_aam=6, gates=2, seed=8), level=Levl(pose=1, half=3),
                            meta={"name": "t"})
    src = tmp_path / "m.avm"
    src.write_bytes(write_avm(m))
    pose = np.linspace(-0.5, 0.5, 6)
    dst = GS.write_setting(src, tmp_path / "s.avm", setting, near_pose=pose)
    x = training_like_signal(16000, seconds=1.5, seed=3)
    tr, rec = _trace(m, x)
    want = GS.apply(tr, rec, setting, pose, m.aam)
    got = avanim.Animator(str(dst)).animate(x.astype(np.float32), 16000).mouth_open
    np.testing.assert_allclose(got, want, atol=2e-4)
    # and against the float reference run on the written file itself
    np.testing.assert_allclose(R.run(read_avm(dst.read_bytes()), x).controls[:, 0], want, atol=1e-6)
    # the setting changes the frames (the test is not trivially true)
    assert np.abs(want - R.run(dataclasses.replace(m, gates=None, level=None), x).controls[:, 0]).max() > 1e-3


def _row(cc, cb, rc, rb, fc, fb, L=0.5, s1=0.7):
    return {"clean": {"closure_hit": cc, "rest_closed": rc, "false_shut": fc, "level": L, "r": 0.6},
            "babble_10": {"closure_hit": cb, "rest_closed": rb, "false_shut": fb, "level": 0.4, "r": 0.5},
            "s1_r": s1}


def test_choose_follows_the_rule() -> None:
    a = _row(0.95, 0.90, 0.97, 0.95, 0.10, 0.20)          # cost 0.20
    b = _row(0.94, 0.86, 0.97, 0.95, 0.08, 0.22)          # cost 0.19, passes
    c = _row(0.99, 0.99, 0.99, 0.99, 0.01, 0.01, L=0.40)  # L below the floor
    d = _row(0.92, 0.95, 0.99, 0.99, 0.01, 0.01)          # clean closure below 0.93
    best, floors = GS.choose([a, b, c, d])
    assert best is b and floors == GS.FLOORS
    # a tie within 0.005 goes to the higher r against s1's lips
    e = _row(0.94, 0.86, 0.97, 0.95, 0.082, 0.22, s1=0.9)
    assert GS.choose([a, b, e])[0] is e
    # nothing passes: babble closure relaxed to 0.80 first
    f = _row(0.94, 0.82, 0.97, 0.95, 0.05, 0.05)
    best, floors = GS.choose([f, d])
    assert best is f and floors["closure_babble"] == 0.80 and floors["closure_clean"] == 0.93
    assert GS.choose([c])[0] is None


def test_grid_is_the_rules() -> None:
    g = GS.grid()
    assert not any(s.near is not None and s.close == (0.01, 0.05) for s in g)
    assert len(g) == (3 + 3 * 2) * 2 * 3
