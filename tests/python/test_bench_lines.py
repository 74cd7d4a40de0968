"""`make bench`'s arithmetic, without timing anything (avanim_train.eval.bench).

- the MACs per output frame it counts from a model's shapes, for both
  schedules, against a hand computation from the shapes of a tiny random
  model (and against the C core's own count, ``avanim_run --info``, which
  adds the peephole multiplies);
- the peer choice: the ratio is taken against the faster of the two peers,
  whichever it is (times injected);
- the int8 variant choice: the fastest one within the error limit;
- the line format: the fields the lead reads (ratio, peer, gmacs,
  peak_share) with the values the arithmetic gives;
- the peak: lanes x issue rate x the clock of /proc/cpuinfo;
- the pieces of a frame (``bench pieces``): how many of each a frame calls,
  against a hand count and against the MAC count, their sum and its line
  with injected times, and ``avanim_pieces``' lines on a real model file
  (that every piece the sum needs is there, at the model's shapes).

No wall-clock time is measured or asserted.
"""
from __future__ import annotations

import re
import subprocess

import pytest

from avanim.avm import write_avm
from avanim_train.eval import bench
from avanim_train.export.randmodel import random_model

# The tiny model: I = 44 cepstra, H1 = 8, H2 = 6, dense 10, D_V = 5 AAM
# parameters, K_VB = 3, G = 2 gates, window K_A = 9 (L = 5, R = 3), stride 2.
SHAPE = dict(hidden1=8, hidden2=6, dense=10, n_aam=5, window=9, left=5, right=3, k_vb=3,
             stride=2, gates=2, seed=3)


@pytest.fixture(scope="module")
def tiny():
    return random_model(**SHAPE)


def _hand_counts() -> dict[str, dict[str, int]]:
    """The same counts by hand, from docs/inference.md section 4's schedules.

    One LSTM step of pair 1: W x = 4*8 x 44 = 1408, U h = 4*8 x 8 = 256;
    of pair 2 (input [hf1; hb1], 16 wide): 4*6 x (16 + 6) = 528.
    Dense: DNS1 10 x 12 = 120, DOUT 15 x 10 = 150, GATE 6 x 10 = 60: 330.
    """
    dense = 10 * 12 + 15 * 10 + 6 * 10
    exact_pair1 = 2 * 9 * 256 + 2 * 2 * 1408      # U h over all 9 frames, W x of the 2 new ones
    exact_pair2 = (6 + 4) * 528                    # forward 0..5, backward 8..5
    stream_pair1 = 2 * (1408 + 256) + 5 * 256 + 2 * 1408  # fw 2 steps; bw 3+2 steps, W x of 2
    stream_pair2 = (2 + 4) * 528                   # forward 2 steps, backward R+1 = 4
    return {
        "exact": {"pair1": exact_pair1, "pair2": exact_pair2, "dense": dense,
                  "matrix": exact_pair1 + exact_pair2 + dense,
                  "peep": 3 * 8 * 18 + 3 * 6 * 10},
        "streaming": {"pair1": stream_pair1, "pair2": stream_pair2, "dense": dense,
                      "matrix": stream_pair1 + stream_pair2 + dense,
                      "peep": 3 * 8 * 7 + 3 * 6 * 6},
    }


def test_macs_match_the_hand_count(tiny) -> None:
    hand = _hand_counts()
    assert hand["exact"]["matrix"] == 15850 and hand["streaming"]["matrix"] == 10922
    for schedule in ("exact", "streaming"):
        assert bench.macs_per_frame(tiny, schedule) == hand[schedule]
    with pytest.raises(ValueError):
        bench.macs_per_frame(tiny, "batch")


def test_macs_match_the_core(tiny, avanim_run, tmp_path) -> None:
    """The C core counts the same products plus the peepholes."""
    path = tmp_path / "tiny.avm"
    path.write_bytes(write_avm(tiny))
    out = subprocess.run([str(avanim_run), str(path), "--info"], check=True,
                         capture_output=True, text=True).stdout
    info = dict(line.split("=", 1) for line in out.splitlines() if "=" in line)
    for schedule in ("exact", "streaming"):
        c = bench.macs_per_frame(tiny, schedule)
        assert int(info["macs_per_frame_" + schedule]) == c["matrix"] + c["peep"]


def test_peer_is_the_faster_one() -> None:
    assert bench.pick_peer({"onnxruntime": 200.0, "onnxruntime-int8": 120.0}) == \
        ("onnxruntime-int8", 120.0)
    assert bench.pick_peer({"onnxruntime": 90.0, "onnxruntime-int8": 120.0}) == \
        ("onnxruntime", 90.0)


def test_int8_variant_is_the_fastest_sane_one() -> None:
    trial = {"dynamic-per-tensor": 100.0, "dynamic-per-channel": 130.0, "static-qdq": 90.0}
    rel = {"dynamic-per-tensor": 0.04, "dynamic-per-channel": 0.01, "static-qdq": 0.5}
    assert bench.pick_int8(trial, rel) == "dynamic-per-tensor"   # static too far off
    assert bench.pick_int8(trial, rel, limit=1.0) == "static-qdq"
    assert bench.pick_int8(trial, rel, limit=0.001) == "dynamic-per-channel"  # none sane


def _fields(line: str) -> dict[str, str]:
    return dict(re.findall(r"(\w+)=(\S+)", line))


@pytest.mark.parametrize("peers, peer, ratio", [
    ({"onnxruntime": 300.0, "onnxruntime-int8": 150.0}, "onnxruntime-int8", "1.50"),
    ({"onnxruntime": 120.0, "onnxruntime-int8": 150.0}, "onnxruntime", "1.20"),
])
def test_frame_line(tiny, peers, peer, ratio) -> None:
    macs = bench.macs_per_frame(tiny, "exact")
    line = bench.frame_line("tiny", "exact", 100.0, peers, "avx2", False, 250.0, 1234, 5678,
                            macs["matrix"] + macs["peep"], macs["matrix"], peak_gmacs=0.5)
    f = _fields(line)
    assert line.startswith("bench model=tiny schedule=exact us_per_frame=100.0 ")
    assert (f["ratio"], f["peer"], f["kernel"]) == (ratio, peer, "avx2")
    assert "forced" not in f
    assert f["matrix_macs"] == "15850" and f["macs_per_frame"] == str(15850 + 612)
    # 15850 MACs in 100 us = 0.1585 GMAC/s; of a 0.5 GMAC/s peak, 0.317
    assert (f["gmacs"], f["peak_share"]) == ("0.16", "0.317")
    forced = bench.frame_line("tiny", "streaming", 50.0, peers, "c", True, 1.0, 1, 1, "?",
                              1000, 10.0)
    assert _fields(forced)["forced"] == "1"


CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 17
model name\t: AMD EPYC
cpu MHz\t\t: 2596.150
"""


def test_peak_is_lanes_times_rate_times_clock() -> None:
    p = bench.peak("avx512vnni", CPUINFO)
    assert (p.insn, p.lanes, p.per_cycle, p.rates) == ("vpdpwssd-zmm", 32, 1.0, "zen4")
    assert p.ghz == pytest.approx(2.59615)
    assert p.gmacs == pytest.approx(32 * 2.59615)
    a = bench.peak("avx2", CPUINFO)
    assert a.macs_per_cycle == 32 and a.gmacs == pytest.approx(p.gmacs)
    assert bench.peak("avx2", CPUINFO, ghz=3.0).gmacs == pytest.approx(96.0)
    other = bench.peak("avx2", CPUINFO.replace(": 25", ": 6"))
    assert other.rates == "assumed-zen4"
    f = _fields(bench.peak_line(p))
    assert (f["kernel"], f["clock_ghz"], f["peak_gmacs"]) == ("avx512vnni", "2.596", "83.1")


# ------------------------------------------------------------------ pieces


def test_piece_counts_match_the_hand_count(tiny) -> None:
    """K_A = 9, L = 5, R = 3, s = 2 (SHAPE), gates on."""
    exact = bench.piece_counts(tiny, "exact")
    assert exact["step"] == {"l1f": 9, "l1b": 9, "l2f": 6, "l2b": 4}
    assert exact["input"] == {"l1f": 2, "l1b": 2, "l2f": 6, "l2b": 4}
    assert exact["zero_start"] == {"l1f": 1, "l1b": 1, "l2f": 1, "l2b": 1}
    assert exact["dense"] == {"dns1": 1, "dout": 1, "gate": 1}
    assert (exact["mfcc"], exact["aam"]) == ({"mfcc": 2}, {"aam": 1})
    stream = bench.piece_counts(tiny, "streaming")
    assert stream["step"] == {"l1f": 2, "l1b": 5, "l2f": 2, "l2b": 4}
    assert stream["input"] == {"l1f": 2, "l1b": 2, "l2f": 2, "l2b": 4}
    assert stream["zero_start"] == {"l1f": 0, "l1b": 1, "l2f": 0, "l2b": 1}
    with pytest.raises(ValueError):
        bench.piece_counts(tiny, "batch")


@pytest.mark.parametrize("schedule", ["exact", "streaming"])
def test_piece_counts_make_the_mac_count(tiny, schedule) -> None:
    """The pieces a frame calls do exactly the matrix products counted."""
    counts = bench.piece_counts(tiny, schedule)
    assert bench.piece_macs(tiny, counts) == bench.macs_per_frame(tiny, schedule)["matrix"]


def _times(counts) -> dict:
    us = {}
    for i, name in enumerate(counts["step"]):
        us[("step", name)] = 1.0 + i      # l1f 1, l1b 2, l2f 3, l2b 4
        us[("product", name)] = 0.25 * (1.0 + i)
        us[("input", name)] = 0.5
    for name in counts["dense"]:
        us[("dense", name)] = 0.1
    us[("mfcc", "mfcc")] = 2.0
    us[("aam", "aam")] = 1.5
    return us


def test_pieces_sum_and_line(tiny) -> None:
    counts = bench.piece_counts(tiny, "exact")
    parts = bench.pieces_sum(counts, _times(counts))
    # products: (9-1) 0.25 + (9-1) 0.5 + (6-1) 0.75 + (4-1) 1.0 = 2 + 4 + 3.75 + 3
    assert parts["products"] == pytest.approx(12.75)
    # gates: 9 0.75 + 9 1.5 + 6 2.25 + 4 3.0
    assert parts["gates"] == pytest.approx(6.75 + 13.5 + 13.5 + 12.0)
    assert parts["inputs"] == pytest.approx(0.5 * (2 + 2 + 6 + 4))
    assert parts["dense"] == pytest.approx(0.3)
    assert (parts["mfcc"], parts["aam"]) == (pytest.approx(4.0), pytest.approx(1.5))
    total = 12.75 + 45.75 + 7.0 + 0.3 + 4.0 + 1.5
    assert parts["sum"] == pytest.approx(total)
    line = bench.pieces_line("tiny", "exact", parts, 70.0,
                             {"onnxruntime": 300.0, "onnxruntime-int8": 142.6})
    f = _fields(line)
    assert line.startswith("bench pieces model=tiny schedule=exact ")
    # the goal: the faster peer (int8, 142.6 us) over 2
    assert (f["goal_us"], f["goal_ratio"], f["peer"]) == ("71.3", "2", "onnxruntime-int8")
    assert (f["sum_us"], f["us_per_frame"]) == (f"{total:.1f}", "70.0")
    assert f["sum_over_goal"] == f"{total / 71.3:.2f}"
    assert f["gates_us"] == "45.8" and f["mfcc_us"] == "4.0"
    stream = bench.pieces_line("tiny", "streaming", parts, 70.0, {"onnxruntime": 90.0})
    assert _fields(stream)["goal_us"] == "30.0"


def test_pieces_tool_lines(tiny, avanim_pieces, tmp_path) -> None:
    path = tmp_path / "tiny.avm"
    path.write_bytes(write_avm(tiny))
    out = subprocess.run([str(avanim_pieces), str(path), "--seconds", "0.001"], check=True,
                         capture_output=True, text=True).stdout
    us = bench.parse_pieces(out)
    for schedule in ("exact", "streaming"):
        counts = bench.piece_counts(tiny, schedule)
        parts = bench.pieces_sum(counts, us)    # every piece it needs is there
        assert parts["sum"] > 0
    rows = {(m[0], m[1]): (int(m[2]), int(m[3])) for m in
            re.findall(r"^piece op=(\w+) layer=(\w+) rows=(\d+) cols=(\d+)", out, re.M)}
    layers = {"l1f": tiny.l1fw, "l1b": tiny.l1bw, "l2f": tiny.l2fw, "l2b": tiny.l2bw}
    for name, layer in layers.items():
        assert rows[("input", name)] == tuple(layer.W.shape)
        assert rows[("step", name)] == rows[("product", name)] == tuple(layer.U.shape)
    assert rows[("dense", "dns1")] == tuple(tiny.dns1.W.shape)
    assert rows[("dense", "dout")] == tuple(tiny.dout.W.shape)
    assert rows[("dense", "gate")] == tuple(tiny.gates.layer.W.shape)
    assert all(v > 0 for v in us.values())


@pytest.mark.parametrize("args, message", [
    (["missing.avm"], "cannot open the model"),
    (["MODEL", "--seconds", "0"], "--seconds takes"),
    (["MODEL", "--seconds", "x"], "--seconds takes"),
    (["MODEL", "--bogus"], "usage"),
    ([], "usage"),
])
def test_pieces_tool_refuses(tiny, avanim_pieces, tmp_path, args, message) -> None:
    path = tmp_path / "tiny.avm"
    path.write_bytes(write_avm(tiny))
    argv = [str(path) if a == "MODEL" else str(tmp_path / a) if a.endswith(".avm") else a
            for a in args]
    proc = subprocess.run([str(avanim_pieces), *argv], capture_output=True, text=True)
    assert proc.returncode == 2 and message in proc.stderr and proc.stdout == ""


def test_pieces_tool_refuses_a_broken_model(avanim_pieces, tmp_path) -> None:
    path = tmp_path / "broken.avm"
    path.write_bytes(b"AVM1" + bytes(60))
    proc = subprocess.run([str(avanim_pieces), str(path)], capture_output=True, text=True)
    assert proc.returncode == 2 and "broken.avm" in proc.stderr and proc.stdout == ""


def test_interleaved_takes_turns_and_keeps_the_least() -> None:
    """The timers run in turn, each for its slice, and each keeps its least
    time with what its timer gave beside it."""
    calls = []
    times = {"a": iter([5.0, 3.0, 4.0]), "b": iter([2.0, 2.5, 1.0])}

    def timer(name):
        def run(sec):
            calls.append((name, sec))
            us = next(times[name])
            return us, f"{name}{us}"
        return run

    best = bench.interleaved({"a": timer("a"), "b": timer("b")}, 1.5, rounds=3)
    assert calls == [("a", 0.5), ("b", 0.5)] * 3
    assert best == {"a": (3.0, "a3.0"), "b": (1.0, "b1.0")}
