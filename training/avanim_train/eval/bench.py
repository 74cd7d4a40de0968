"""`make bench`: what the C core costs, beside onnxruntime on the same network.

For each trained model in models/ that has its .onnx beside it (the shipped
default and live models, and large where present), and for random int8
models of the shipped layout with hidden sizes 64, 128 and 256 (256 cells
with a 2000-unit dense layer is the paper's size), this times two peers, one
thread each, fed one window of real speech features per call as a streaming
host would:

- ``onnxruntime``: the float ONNX export of the same network;
- ``onnxruntime-int8``: the same graph through
  ``onnxruntime.quantization``: ``quantize_dynamic`` (int8 weights, per
  tensor and per channel; LSTM -> DynamicQuantizeLSTM, Gemm -> MatMulInteger)
  and ``quantize_static`` (QDQ, int8 weights per channel and activations,
  calibrated on real speech windows through the bench's front end); the
  fastest of the three whose error against float onnxruntime is within
  ``INT8_SANE`` is the peer (``variant=``);

then runs the C core over speech with both schedules (``build/avanim_run
--bench``, CPU time, one thread). The two peers and the two schedules are
timed in turn, in ``--rounds`` slices each, and each keeps its least time
(:func:`interleaved`: this shared machine's speed changes by up to 2x from
one minute to the next, so the peers and the core are timed under the same
conditions). It prints

    bench peak cpu=... kernel=... insn=... lanes=... per_cycle=... clock_ghz=... peak_gmacs=...
    bench int8-check model=M peer=onnxruntime-int8 ... relative=... core_relative=...
    bench model=M schedule=onnxruntime us_per_frame=...
    bench model=M schedule=onnxruntime-int8 us_per_frame=... variant=...
    bench model=M schedule=exact us_per_frame=... ratio=... peer=... kernel=... rtf=...
          state_bytes=... model_bytes=... macs_per_frame=... matrix_macs=... gmacs=... peak_share=...
    bench model=M schedule=streaming ...
    bench pieces model=M schedule=S sum_us=... us_per_frame=... goal_us=... goal_ratio=...
          peer=... sum_over_goal=... products_us=... gates_us=... inputs_us=...
          dense_us=... mfcc_us=... aam_us=...

ratio = the faster peer's us_per_frame / ours (> 1: the C core is faster;
``peer=`` names it). The ONNX graph is exactly the exact schedule's network,
and ours also runs the MFCC front end and AAM synthesis inside its time.
``int8-check`` is the int8 peer's error against float onnxruntime on the
same windows (aam and gate outputs), beside the C core's own int8 network
(``qreference``, bit-identical to the core) on those windows: the int8 peer
is only a fair peer if it is about as close.

``matrix_macs`` is the int8 multiply-adds per output frame of the matrix
products the schedule computes, counted here from the network shapes in
the .avm (:func:`macs_per_frame`; ``macs_per_frame`` is the core's own
figure from ``avanim_run --info``, which also counts the peephole
multiplies, and the two are checked against each other); ``gmacs`` is
``matrix_macs / us_per_frame / 1e3`` (GMAC/s achieved), ``peak_share`` that
over the core's int8 peak (:func:`peak`, docs/performance.md: the multiply
instruction of the kernel the core picks, its lanes, its issue rate, the
clock of /proc/cpuinfo).

``pieces`` is the frame as the sum of its pieces, each timed alone in a
hot loop at the model's shapes by ``build/avanim_pieces`` (:func:`piece_counts`
says how many of each a frame calls), beside the frame's own time and the
goal's: the faster peer's time over 2 (exact) or 3 (streaming). The sum is
within about 10 % of the frame (in the frame the next W x overlaps the
previous step's gates), so ``sum_over_goal`` says how much faster the pieces
must get, on average, for the goal (docs/performance.md section 5).

kernel= is the matrix kernel the core used (libavanim/src/kernels_simd.h);
--all-kernels adds a line per schedule for every kernel this CPU has
(AVANIM_KERNEL=name). Finally it measures how far the streaming schedule
departs from the exact one on real speech.

This is a benchmark, not a test: nothing here asserts a time.
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avanim.avm import AvmModel, read_avm, write_avm
from avanim_train.export.onnx_export import export_onnx
from avanim_train.export.randmodel import random_model
from avanim_train import paths

ROOT = paths.ROOT
RUN = ROOT / "build" / "avanim_run"
GRID = paths.SHARED / "grid-s1" / "audio"

KERNELS = ROOT / "build" / "avanim_kernels"
PIECES = ROOT / "build" / "avanim_pieces"
SIZES = {  # name: (hidden1, hidden2, dense)
    "h64": (64, 64, 256),
    "h128": (128, 128, 512),
    "h256": (256, 256, 2000),
}
N_AAM = 30
FALLBACK_DENSE = 512  # where a size's dense layer is wider than an int8 matrix may be
PEER_FLOAT = "onnxruntime"
PEER_INT8 = "onnxruntime-int8"
CALIB_WINDOWS = 32  # windows of real speech that calibrate the static QDQ model
INT8_SANE = 0.10  # the largest aam error (rmse / std) an int8 peer may have against float


def speech(seconds: float = 6.0) -> np.ndarray:
    """Real speech at 16 kHz: GRID sentences end to end (or a speech-like
    synthetic signal where the corpus is absent)."""
    try:
        import soundfile as sf

        parts, total = [], 0
        for path in sorted(GRID.glob("*.flac"))[:8]:
            x, sr = sf.read(path, dtype="float32")
            if sr != 16000:
                continue
            parts.append(x)
            total += len(x)
            if total >= seconds * 16000:
                break
        if parts:
            return np.concatenate(parts)[: int(seconds * 16000)]
    except (ImportError, RuntimeError):
        pass
    from avanim_train.export.randmodel import training_like_signal

    return training_like_signal(16000, seconds=seconds).astype(np.float32)


# ------------------------------------------------------------ MACs per frame


def _lstm_macs(layer: Any) -> tuple[int, int]:
    """(W x, U h) multiply-adds of one step: 4H*I and 4H*H."""
    four_h, n_in = layer.W.shape
    return int(four_h) * int(n_in), int(four_h) * int(layer.U.shape[1])


def macs_per_frame(model: AvmModel, schedule: str) -> dict[str, int]:
    """Multiply-adds per output frame (= per window) that the C core's
    schedule computes, from the network shapes (docs/inference.md section 4).

    Keys: ``pair1``, ``pair2``, ``dense`` (DNS1, DOUT and the GATE layer),
    ``matrix`` (their sum: the int8 matrix products, what the kernels run)
    and ``peep`` (the float peephole multiplies, 3H per step, which the
    core's ``macs_per_frame_*`` of ``--info`` adds).

    Exact (with the ring of pair 1's ``W x``, as ``avanim_run`` runs it): pair
    1 both directions over the K_A frames (``U h`` each step), its ``W x``
    once per new frame (s = stride per window, both directions); pair 2
    forward over 0..L (L+1 steps) and backward over K_A-1..L (K_A-L steps).
    Streaming: pair 1 forward s steps, backward R+s steps with ``W x`` of
    the s new frames only (its ring of R+s frames); pair 2 forward s steps,
    backward R+1 steps.
    """
    c = model.conf
    k_a, left, right, s = c.window, c.left, c.right, c.stride
    w1f, u1f = _lstm_macs(model.l1fw)
    w1b, u1b = _lstm_macs(model.l1bw)
    w2f, u2f = _lstm_macs(model.l2fw)
    w2b, u2b = _lstm_macs(model.l2bw)
    h1, h2 = model.l1fw.hidden, model.l2fw.hidden
    if schedule == "exact":
        st1f = st1b = k_a                       # U h steps of pair 1, per direction
        new1f = new1b = s                       # W x: the s new frames (ring)
        st2f, st2b = left + 1, k_a - left
    elif schedule == "streaming":
        st1f, st1b = s, right + s
        new1f = new1b = s
        st2f, st2b = s, right + 1
    else:
        raise ValueError(f"schedule {schedule!r}")
    pair1 = new1f * w1f + st1f * u1f + new1b * w1b + st1b * u1b
    pair2 = st2f * (w2f + u2f) + st2b * (w2b + u2b)
    dense = model.dns1.W.size + model.dout.W.size
    if model.gates is not None:
        dense += model.gates.layer.W.size
    peep = 3 * h1 * (st1f + st1b) + 3 * h2 * (st2f + st2b)
    return {"pair1": int(pair1), "pair2": int(pair2), "dense": int(dense),
            "matrix": int(pair1 + pair2 + dense), "peep": int(peep)}


# ----------------------------------------------------------------- the pieces


def piece_counts(model: AvmModel, schedule: str) -> dict[str, dict[str, int]]:
    """How many times one output frame of the schedule calls each piece that
    ``build/avanim_pieces`` times (docs/performance.md section 5), by op and
    layer: ``step`` (U h and the gates of one LSTM step), ``input`` (W x of
    one input), ``dense``, ``mfcc`` (one MFCC frame) and ``aam`` (one AAM
    vector); and under ``zero_start`` the runs that start from h = 0, whose
    first step skips U h (nnet.c), so one ``product`` each comes off.

    The steps and inputs are those of :func:`macs_per_frame` (the same
    schedules): exact, pair 1 both directions over the K_A frames with the W
    x of the s new frames (the ring), pair 2 forward L+1 and backward K_A-L
    steps with their W x; streaming, pair 1 forward s steps and backward R+s,
    the W x of the s new frames for each, pair 2 forward s and backward R+1
    steps with their W x. s MFCC frames and one AAM vector per output frame.
    """
    c = model.conf
    k_a, left, right, s = c.window, c.left, c.right, c.stride
    if schedule == "exact":
        steps = {"l1f": k_a, "l1b": k_a, "l2f": left + 1, "l2b": k_a - left}
        zero = {"l1f": 1, "l1b": 1, "l2f": 1, "l2b": 1}
    elif schedule == "streaming":
        steps = {"l1f": s, "l1b": right + s, "l2f": s, "l2b": right + 1}
        zero = {"l1f": 0, "l1b": 1, "l2f": 0, "l2b": 1}
    else:
        raise ValueError(f"schedule {schedule!r}")
    inputs = {"l1f": s, "l1b": s, "l2f": steps["l2f"], "l2b": steps["l2b"]}
    dense = {"dns1": 1, "dout": 1}
    if model.gates is not None:
        dense["gate"] = 1
    return {"step": steps, "input": inputs, "dense": dense, "zero_start": zero,
            "mfcc": {"mfcc": s}, "aam": {"aam": 1}}


def piece_macs(model: AvmModel, counts: dict[str, dict[str, int]]) -> int:
    """The matrix multiply-adds of the counted pieces (U h of every step, W x
    of every input, the dense layers): :func:`macs_per_frame`'s ``matrix``."""
    layers = {"l1f": model.l1fw, "l1b": model.l1bw, "l2f": model.l2fw, "l2b": model.l2bw}
    total = 0
    for name, n in counts["step"].items():
        total += n * _lstm_macs(layers[name])[1]
    for name, n in counts["input"].items():
        total += n * _lstm_macs(layers[name])[0]
    dense = {"dns1": model.dns1, "dout": model.dout}
    if model.gates is not None:
        dense["gate"] = model.gates.layer
    for name, n in counts["dense"].items():
        total += n * int(dense[name].W.size)
    return total


def parse_pieces(text: str) -> dict[tuple[str, str], float]:
    """``avanim_pieces``' lines: {(op, layer): us per call}."""
    out = {}
    for m in re.finditer(r"^piece op=(\w+) layer=(\w+) .*\bus=([\d.]+)$", text, re.M):
        out[(m.group(1), m.group(2))] = float(m.group(3))
    return out


def pieces_sum(counts: dict[str, dict[str, int]], us: dict[tuple[str, str], float]
              ) -> dict[str, float]:
    """us per output frame of the pieces, summed by kind: ``products`` (U h),
    ``gates`` (a step less its product), ``inputs`` (W x), ``dense``,
    ``mfcc``, ``aam`` and ``sum`` (all)."""
    products = gates = 0.0
    for name, n in counts["step"].items():
        prod = us[("product", name)]
        products += (n - counts["zero_start"][name]) * prod
        gates += n * max(us[("step", name)] - prod, 0.0)
    inputs = sum(n * us[("input", name)] for name, n in counts["input"].items())
    dense = sum(n * us[("dense", name)] for name, n in counts["dense"].items())
    mfcc = counts["mfcc"]["mfcc"] * us[("mfcc", "mfcc")]
    aam = counts["aam"]["aam"] * us[("aam", "aam")]
    parts = {"products": products, "gates": gates, "inputs": inputs, "dense": dense,
             "mfcc": mfcc, "aam": aam}
    parts["sum"] = sum(parts.values())
    return parts


GOAL_RATIO = {"exact": 2.0, "streaming": 3.0}  # issue 26: against the faster peer


def pieces_line(name: str, schedule: str, parts: dict[str, float], us: float,
               peers: dict[str, float]) -> str:
    """The frame as the sum of its pieces, each at its hot-loop speed, beside
    the frame's own time and the goal's (the faster peer's time over the goal
    ratio)."""
    peer, peer_us = pick_peer(peers)
    goal = peer_us / GOAL_RATIO[schedule]
    kinds = " ".join(f"{k}_us={parts[k]:.1f}" for k in
                     ("products", "gates", "inputs", "dense", "mfcc", "aam"))
    return (f"bench pieces model={name} schedule={schedule} sum_us={parts['sum']:.1f} "
            f"us_per_frame={us:.1f} goal_us={goal:.1f} goal_ratio={GOAL_RATIO[schedule]:g} "
            f"peer={peer} sum_over_goal={parts['sum'] / goal:.2f} {kinds}")


# ---------------------------------------------------------------- the peak


@dataclass(frozen=True)
class Peak:
    """The core's int8 peak: ``lanes`` multiply-adds per instruction of the
    kernel's multiply, ``per_cycle`` of them issued per cycle, ``ghz``."""

    cpu: str
    kernel: str
    insn: str
    lanes: int
    per_cycle: float
    ghz: float
    clock_from: str
    rates: str

    @property
    def macs_per_cycle(self) -> float:
        return self.lanes * self.per_cycle

    @property
    def gmacs(self) -> float:
        return self.macs_per_cycle * self.ghz


# The multiply of each kernel (libavanim/src/kernels_x86.c: int8 weights
# widened to int16, int16 x int16 pair sums into int32 lanes): the instruction,
# its multiply-adds, and how many issue per cycle on AMD Zen 4 (two 256-bit
# pipes multiply integers; a 512-bit operation takes both: docs/performance.md).
# "c" is the portable loop: one scalar imul-add per MAC, taken at one a cycle.
KERNEL_MULTIPLY = {
    "avx512vnni": ("vpdpwssd-zmm", 32, 1.0),
    "avx512bw": ("vpmaddwd-zmm", 32, 1.0),
    "avx2": ("vpmaddwd-ymm", 16, 2.0),
    "sse41": ("pmaddwd-xmm", 8, 2.0),
    "c": ("imul", 1, 1.0),
}


def cpu_clock(cpuinfo: str) -> tuple[float, str, str, int, int]:
    """(GHz, where it was read, model name, family, model) from /proc/cpuinfo
    text: ``cpu MHz`` of the first processor (under KVM the nominal clock)."""
    def field(name: str) -> str:
        m = re.search(rf"^{name}\s*:\s*(.*)$", cpuinfo, re.M)
        return m.group(1).strip() if m else ""
    mhz = field("cpu MHz")
    fam, mod = field("cpu family"), field("model")
    return (float(mhz) / 1e3 if mhz else float("nan"), "/proc/cpuinfo" if mhz else "none",
            field("model name") or "?", int(fam) if fam.isdigit() else -1,
            int(mod) if mod.isdigit() else -1)


def peak(kernel: str, cpuinfo: str, ghz: float | None = None) -> Peak:
    """The int8 peak of the kernel the core picks on this CPU."""
    mhz_ghz, source, name, fam, mod = cpu_clock(cpuinfo)
    if ghz is not None:
        mhz_ghz, source = ghz, "--clock-ghz"
    insn, lanes, per_cycle = KERNEL_MULTIPLY.get(kernel, ("?", 0, 0.0))
    zen4 = fam == 25 and (0x10 <= mod <= 0x1F or 0x60 <= mod <= 0x7F or 0xA0 <= mod <= 0xAF)
    rates = "zen4" if zen4 else "assumed-zen4"
    return Peak(name, kernel, insn, lanes, per_cycle, mhz_ghz, source, rates)


def peak_line(p: Peak) -> str:
    return (f"bench peak cpu=\"{p.cpu}\" kernel={p.kernel} insn={p.insn} lanes={p.lanes} "
            f"per_cycle={p.per_cycle:g} rates={p.rates} clock_ghz={p.ghz:.3f} "
            f"clock_from={p.clock_from} peak_gmacs={p.gmacs:.1f}")


# ----------------------------------------------------------------- the peers


def pick_peer(peers: dict[str, float]) -> tuple[str, float]:
    """The faster peer (fewest us per frame): (name, us)."""
    name = min(peers, key=lambda k: peers[k])
    return name, peers[name]


def frame_line(name: str, schedule: str, us: float, peers: dict[str, float], kernel: str,
               forced: bool, rtf: float, state_bytes: int, model_bytes: int, core_macs: Any,
               matrix_macs: int, peak_gmacs: float) -> str:
    """One exact or streaming line: the ratio against the faster peer, the
    achieved GMAC/s and its share of the peak."""
    peer, peer_us = pick_peer(peers)
    gmacs = matrix_macs / us / 1e3
    share = gmacs / peak_gmacs if peak_gmacs > 0 else float("nan")
    return (f"bench model={name} schedule={schedule} us_per_frame={us:.1f} "
            f"ratio={peer_us / us:.2f} peer={peer} kernel={kernel}"
            f"{' forced=1' if forced else ''} rtf={rtf:.2f} "
            f"state_bytes={state_bytes} model_bytes={model_bytes} "
            f"macs_per_frame={core_macs} matrix_macs={matrix_macs} "
            f"gmacs={gmacs:.2f} peak_share={share:.3f}")


def _session(path: Path) -> Any:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def time_session(sess: Any, x: np.ndarray, seconds: float) -> float:
    """Microseconds per window (= per output frame), one thread, CPU time."""
    name = sess.get_inputs()[0].name
    for _ in range(5):
        sess.run(None, {name: x})
    n, t0 = 0, time.process_time()
    while True:
        sess.run(None, {name: x})
        n += 1
        dt = time.process_time() - t0
        if dt >= seconds:
            return 1e6 * dt / n


def speech_windows(model: AvmModel, signal: np.ndarray) -> np.ndarray:
    """Every window (stride apart) of the signal's normalised features, the
    network's input (n, 1, K_A, C) float32: the reference front end
    (avanim_train.export.reference.features, the C core's MFCC)."""
    from avanim_train.export.reference import features

    f = features(model, signal.astype(np.float64)).astype(np.float32)
    k_a, s = model.conf.window, model.conf.stride
    starts = range(0, len(f) - k_a + 1, s)
    return np.stack([f[i:i + k_a] for i in starts])[:, None]


def int8_variants(onnx_path: Path, calib: np.ndarray, tmp: Path) -> dict[str, Path]:
    """The int8 candidates of one float graph: dynamic per tensor, dynamic per
    channel, static QDQ (per channel, calibrated on ``calib`` windows). A
    variant onnxruntime cannot build is left out (with a note)."""
    import logging

    from onnxruntime.quantization import (CalibrationDataReader, QuantFormat, QuantType,
                                          quantize_dynamic, quantize_static)

    logging.getLogger().setLevel(logging.ERROR)  # its "consider pre-processing" advice
    name = onnx_path.stem
    input_name = _session(onnx_path).get_inputs()[0].name
    out: dict[str, Path] = {}
    for per_channel in (False, True):
        variant = "dynamic-per-channel" if per_channel else "dynamic-per-tensor"
        p = tmp / f"{name}.{variant}.onnx"
        quantize_dynamic(str(onnx_path), str(p), weight_type=QuantType.QInt8,
                         per_channel=per_channel)
        out[variant] = p

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.it = iter([{input_name: w} for w in calib])

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.it, None)

    p = tmp / f"{name}.static-qdq.onnx"
    try:
        quantize_static(str(onnx_path), str(p), Reader(), quant_format=QuantFormat.QDQ,
                        per_channel=True, weight_type=QuantType.QInt8,
                        activation_type=QuantType.QInt8)
        out["static-qdq"] = p
    except Exception as e:  # noqa: BLE001 - a peer variant, not the bench, failed
        print(f"bench note: static QDQ of {onnx_path.name} not built: {e}", file=sys.stderr)
    return out


def run_windows(sess: Any, windows: np.ndarray) -> list[np.ndarray]:
    """Every output of the graph over the windows, stacked (one call each)."""
    name = sess.get_inputs()[0].name
    outs = [sess.run(None, {name: w}) for w in windows]
    return [np.concatenate([o[k] for o in outs]) for k in range(len(outs[0]))]


def core_window_outputs(model: AvmModel, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The C core's int8 network on the same windows (qreference's exact
    schedule, bit-identical to the core): (aam (n, K_VB, D_V), gate logits
    (n, K_VB, G)), or None for a float model."""
    if not model.is_int8:
        return None
    from avanim_train.export import qreference as Q

    net = Q.QNet.of(model)
    x = Q.q15(np.transpose(windows[:, 0], (1, 0, 2)), net.input_exp)  # (K_A, n, C)
    y, _ = Q._exact(net, x, model.conf.left, model.conf.k_vb)
    y = np.asarray(y, dtype=np.float64)
    d_v = model.conf.n_aam
    return y[..., :d_v], y[..., d_v:]


def _rel(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(rmse of a - b, rmse / std of b)."""
    rmse = float(np.sqrt(np.mean((np.asarray(a, np.float64) - b) ** 2))) if b.size else 0.0
    std = float(np.std(b)) if b.size else 0.0
    return rmse, rmse / std if std > 0 else 0.0


def int8_check_line(name: str, variant: str, ref: list[np.ndarray], int8: list[np.ndarray],
                    core: tuple[np.ndarray, np.ndarray] | None) -> str:
    """The int8 peer's error against float onnxruntime on real speech windows,
    beside the C core's own int8 network's (aam, then the gate logits)."""
    aam_ref = ref[0].reshape(len(ref[0]), -1)
    aam_rmse, aam_rel = _rel(int8[0].reshape(aam_ref.shape), aam_ref)
    line = (f"bench int8-check model={name} peer={PEER_INT8} variant={variant} "
            f"windows={len(aam_ref)} aam_rmse={aam_rmse:.4g} aam_std={np.std(aam_ref):.4g} "
            f"relative={aam_rel:.4f}")
    if len(ref) > 1 and ref[1].size:
        g_ref = ref[1].reshape(len(ref[1]), -1)
        _, g_rel = _rel(int8[1].reshape(g_ref.shape), g_ref)
        line += f" gate_relative={g_rel:.4f}"
    if core is not None:
        _, c_rel = _rel(core[0].reshape(aam_ref.shape), aam_ref)
        line += f" core_relative={c_rel:.4f}"
        if len(ref) > 1 and ref[1].size and core[1].size:
            g_ref = ref[1].reshape(len(ref[1]), -1)
            _, cg_rel = _rel(core[1].reshape(g_ref.shape), g_ref)
            line += f" core_gate_relative={cg_rel:.4f}"
    return line


def pick_int8(trial: dict[str, float], relative: dict[str, float],
              limit: float = INT8_SANE) -> str:
    """The fastest int8 variant whose aam error against float onnxruntime is
    within ``limit`` (relative to the outputs' spread); the most accurate one
    if none is."""
    sane = [v for v in trial if relative[v] <= limit]
    if not sane:
        return min(relative, key=lambda v: relative[v])
    return min(sane, key=lambda v: trial[v])


@dataclass
class Peers:
    """The two peers' sessions on one real-speech window, and what the int8
    choice printed (its line is printed once it is timed)."""

    x: np.ndarray
    sessions: dict[str, Any]
    int8_note: str


def time_peers(name: str, model: AvmModel, onnx_path: Path, signal: np.ndarray,
               seconds: float, tmp: Path) -> Peers:
    """Both peers on one real-speech window; prints the int8 check. The int8
    peer is the fastest sane one of :func:`int8_variants` (each timed for a
    third of ``seconds``; sane: :func:`pick_int8`); both peers are then timed
    beside the core (:func:`interleaved`)."""
    windows = speech_windows(model, signal)
    x = windows[len(windows) // 2]
    float_sess = _session(onnx_path)
    step = max(1, len(windows) // CALIB_WINDOWS)
    variants = int8_variants(onnx_path, windows[::step][:CALIB_WINDOWS], tmp)
    sessions = {v: _session(p) for v, p in variants.items()}
    check = windows[::max(1, len(windows) // 64)]
    ref = run_windows(float_sess, check)
    outs = {v: run_windows(s, check) for v, s in sessions.items()}
    relative = {v: _rel(o[0].reshape(ref[0].shape), ref[0])[1] for v, o in outs.items()}
    trial = {v: time_session(s, x, seconds / 3) for v, s in sessions.items()}
    best = pick_int8(trial, relative)
    others = " ".join(f"{v}={trial[v]:.1f}/{relative[v]:.4f}" for v in trial)
    print(int8_check_line(name, best, ref, outs[best], core_window_outputs(model, check)),
          flush=True)
    return Peers(x, {PEER_FLOAT: float_sess, PEER_INT8: sessions[best]},
                 f"variant={best} trial_us/relative {others}")


ROUNDS = 5  # each measurement in this many slices, taken in turn with the others


def interleaved(timers: dict[str, Any], seconds: float, rounds: int = ROUNDS
                ) -> dict[str, tuple[float, Any]]:
    """Each timer (seconds -> (us per frame, anything)) for ``seconds /
    rounds`` at a time, all of them in turn, ``rounds`` times; the least us
    of each, with what its timer gave beside it. This machine's speed can
    change by 2x from one minute to the next (a shared host): slices taken
    in turn put the peers and the core under the same conditions, and the
    least is the least disturbed."""
    best: dict[str, tuple[float, Any]] = {}
    for _ in range(rounds):
        for name, timer in timers.items():
            us, extra = timer(seconds / rounds)
            if name not in best or us < best[name][0]:
                best[name] = (us, extra)
    return best


# ------------------------------------------------------------------ the core


def run_c(model: Path, pcm: Path, schedule: str, seconds: float,
          kernel: str | None = None) -> dict[str, float | str]:
    env = dict(os.environ)
    env.pop("AVANIM_KERNEL", None)
    if kernel:
        env["AVANIM_KERNEL"] = kernel
    out = subprocess.run([str(RUN), str(model), str(pcm), "-", "--schedule", schedule,
                          "--bench", str(seconds)], check=True, capture_output=True, text=True,
                         env=env)
    r: dict[str, float | str] = {k: float(v) for k, v in re.findall(r"(\w+)=([\d.]+)\b", out.stdout)}
    m = re.search(r"kernel=(\w+)", out.stdout)
    r["kernel"] = m.group(1) if m else "?"
    return r


def kernels_available() -> list[str]:
    """The matrix kernels this CPU runs (build/avanim_kernels), best last."""
    if not KERNELS.exists():
        return []
    out = subprocess.run([str(KERNELS)], check=True, capture_output=True, text=True).stdout
    m = re.search(r"^available=(.*)$", out, re.M)
    return m.group(1).split(",") if m else []


def kernel_selected() -> str:
    """The matrix kernel the core picks here (build/avanim_kernels)."""
    if not KERNELS.exists():
        return "?"
    env = dict(os.environ)
    env.pop("AVANIM_KERNEL", None)
    out = subprocess.run([str(KERNELS)], check=True, capture_output=True, text=True,
                         env=env).stdout
    m = re.search(r"^kernel=(\w+)", out, re.M)
    return m.group(1) if m else "?"


def model_info(model: Path) -> dict[str, str]:
    out = subprocess.run([str(RUN), str(model), "--info"], check=True, capture_output=True,
                         text=True)
    return dict(line.split("=", 1) for line in out.stdout.splitlines() if "=" in line)


def run_frames(model: Path, pcm: Path, schedule: str, n_aam: int) -> np.ndarray:
    with tempfile.NamedTemporaryFile(suffix=".f32") as f:
        out = subprocess.run([str(RUN), str(model), str(pcm), f.name, "--schedule", schedule],
                             check=True, capture_output=True, text=True)
        rec = int(re.search(r"record=(\d+)", out.stdout).group(1))
        data = np.fromfile(f.name, dtype="<f4").reshape(-1, rec)
    return data[:, 1:1 + n_aam]


def shipped_models() -> list[Path]:
    """The trained models in models/ that have their float ONNX export beside them."""
    return sorted(p for p in (ROOT / "models").glob("*.avm")
                  if not p.stem.endswith("-f32") and p.with_suffix(".onnx").is_file())


def bench_one(name: str, avm: Path, onnx_path: Path, pcm: Path, signal: np.ndarray,
              seconds: float, pk: Peak, tmp: Path, all_kernels: bool = False,
              rounds: int = ROUNDS) -> None:
    """One model: both peers, then the C core's two schedules (with the kernel
    it picks, and with every kernel if asked)."""
    info = model_info(avm)
    model = read_avm(avm.read_bytes())
    pp = time_peers(name, model, onnx_path, signal, seconds, tmp)
    counts = {s: macs_per_frame(model, s) for s in ("exact", "streaming")}
    for s, c in counts.items():
        core = info.get("macs_per_frame_" + s)
        if core is not None and int(core) != c["matrix"] + c["peep"]:
            print(f"bench warning: model={name} schedule={s} counted {c['matrix']} matrix + "
                  f"{c['peep']} peephole MACs, the core says {core}", file=sys.stderr, flush=True)
    kernels: list[str | None] = [None]
    if all_kernels:
        kernels += kernels_available()
    def peer_timer(sess: Any) -> Any:
        return lambda sec: (time_session(sess, pp.x, sec), None)

    def core_timer(schedule: str) -> Any:
        def timer(sec: float) -> tuple[float, dict[str, float | str]]:
            r = run_c(avm, pcm, schedule, sec)
            return float(r["us_per_frame"]), r
        return timer

    def pieces_timer(sec: float) -> tuple[float, dict[tuple[str, str], float]]:
        # the ~17 pieces share the slice; the round whose pieces add up least is kept
        out = subprocess.run([str(PIECES), str(avm), "--seconds", f"{sec / 17:g}"],
                             check=True, capture_output=True, text=True).stdout
        us = parse_pieces(out)
        return sum(us.values()), us

    timers = {p: peer_timer(sess) for p, sess in pp.sessions.items()}
    timers.update({s: core_timer(s) for s in ("exact", "streaming")})
    timers["pieces"] = pieces_timer
    best = interleaved(timers, seconds, rounds)
    pieces = best["pieces"][1]
    peers = {p: best[p][0] for p in pp.sessions}
    print(f"bench model={name} schedule={PEER_FLOAT} us_per_frame={peers[PEER_FLOAT]:.1f}",
          flush=True)
    print(f"bench model={name} schedule={PEER_INT8} us_per_frame={peers[PEER_INT8]:.1f} "
          f"{pp.int8_note}", flush=True)
    for kernel in kernels:
        for schedule in ("exact", "streaming"):
            r = best[schedule][1] if kernel is None else run_c(avm, pcm, schedule, seconds, kernel)
            print(frame_line(name, schedule, float(r["us_per_frame"]), peers, str(r["kernel"]),
                             kernel is not None, float(r["rtf"]), int(r["state_bytes"]),
                             avm.stat().st_size, info.get("macs_per_frame_" + schedule, "?"),
                             counts[schedule]["matrix"], pk.gmacs), flush=True)
            if kernel is None:
                parts = pieces_sum(piece_counts(model, schedule), pieces)
                print(pieces_line(name, schedule, parts, float(r["us_per_frame"]), peers),
                      flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="CPU seconds per measurement")
    ap.add_argument("--rounds", type=int, default=ROUNDS,
                    help="slices per measurement, taken in turn with the others (the least kept)")
    ap.add_argument("--sizes", nargs="*", default=["h256"],
                    help=f"random int8 models to add (of {', '.join(SIZES)}; default h256, the "
                         "paper's size: the shipped models are the others)")
    ap.add_argument("--models", nargs="*", default=None,
                    help="shipped models to run, by stem (default: every one with its .onnx)")
    ap.add_argument("--all-kernels", action="store_true",
                    help="also every matrix kernel this CPU has, forced (AVANIM_KERNEL)")
    ap.add_argument("--clock-ghz", type=float, default=None,
                    help="the clock of the peak (default: cpu MHz of /proc/cpuinfo)")
    args = ap.parse_args(argv)
    if args.seconds <= 0:
        ap.error("--seconds must be > 0")
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    if not RUN.exists():
        print(f"bench: {RUN} missing: run `make` first", file=sys.stderr)
        return 2

    try:
        cpuinfo = Path("/proc/cpuinfo").read_text()
    except OSError:
        cpuinfo = ""
    pk = peak(kernel_selected(), cpuinfo, args.clock_ghz)
    print(peak_line(pk), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        pcm = tmp / "speech.f32"
        signal = speech()
        signal.astype("<f4").tofile(pcm)
        for avm in shipped_models():
            if args.models is not None and avm.stem not in args.models:
                continue
            bench_one(avm.stem, avm, avm.with_suffix(".onnx"), pcm, signal, args.seconds, pk,
                      tmp, args.all_kernels, args.rounds)
        for name in args.sizes:
            h1, h2, dense = SIZES[name]
            int8_model = random_model(h1, h2, dense, n_aam=N_AAM, seed=1, int8=True)
            try:
                blob = write_avm(int8_model)
            except ValueError as e:
                # e.g. the paper's 2000-unit dense layer: more columns than the int8
                # format takes (DOUT.W); measure the nearest size it does take.
                print(f"bench model={name} skipped: {e}", flush=True)
                dense = FALLBACK_DENSE
                name = f"{name}d{dense}"
                int8_model = random_model(h1, h2, dense, n_aam=N_AAM, seed=1, int8=True)
                blob = write_avm(int8_model)
            avm = tmp / f"{name}.avm"
            avm.write_bytes(blob)
            onnx_path = tmp / f"{name}.onnx"
            # the int8 model's dequantised weights: the very network the core runs
            # (the float random model of the same seed differs by its rounding)
            export_onnx(read_avm(blob), onnx_path)
            bench_one(name, avm, onnx_path, pcm, signal, args.seconds, pk, tmp,
                      args.all_kernels, args.rounds)

            exact = run_frames(avm, pcm, "exact", N_AAM)
            stream = run_frames(avm, pcm, "streaming", N_AAM)
            rmse = float(np.sqrt(np.mean((exact - stream) ** 2)))
            std = float(exact.std())
            print(f"bench departure model={name} streaming_vs_exact_rmse={rmse:.4f} "
                  f"output_std={std:.4f} relative={rmse / std:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
