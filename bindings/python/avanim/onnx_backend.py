"""The onnxruntime backend: the float ``.onnx`` export of a model, driven
from audio by the numpy front end (:mod:`avanim.mfcc`).

The graph computes one window of the **exact** schedule
(docs/inference.md section 4): normalised features [1, K_A, C] in,
K_VB AAM vectors [1, K_VB, D_V] out. This module does the rest of
sections 3-7 around it: windows w = -(K_VB/2), -(K_VB/2)+1, ... centred on
MFCC frame w*s (silence vector before the signal), each run once MFCC frame
w*s + R exists; the overlap average of the K_VB predictions of each output
frame; the end-of-stream zeros; and the AAM synthesis of landmarks and
controls from the model's AAMS section. It exists to check the C core
against an independent runtime, not to replace it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .frames import Frames
from .mfcc import MfccConfig, StreamingMfcc
from .model import Model

__all__ = ["OnnxEngine", "synthesize"]


def synthesize(model: Model, aam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Landmarks (n, NL, 2) and controls (n, 3) of AAM vectors (n, D_V)
    (docs/inference.md section 6), float32."""
    sec = model.sections
    a = np.asarray(aam, dtype=np.float64)
    pts = (sec.shape_mean.reshape(-1).astype(np.float64) + a @ sec.shape_basis.T.astype(np.float64))
    pts = pts.reshape(len(a), -1, 2)
    ctl = np.zeros((len(a), 3))
    for j, c in enumerate(sec.controls):
        dist = np.linalg.norm(pts[:, c.p] - pts[:, c.q], axis=-1)
        ctl[:, j] = np.maximum((dist - c.lo) / (c.hi - c.lo), 0.0)
    return pts.astype(np.float32), ctl.astype(np.float32)


class OnnxEngine:
    """Model-rate float samples in, :class:`Frames` out (exact schedule)."""

    def __init__(self, model: Model, onnx_path: str | os.PathLike):
        try:
            import onnxruntime as ort
        except ImportError as exc:
            raise ImportError("backend='onnx' needs onnxruntime (pip install onnxruntime)") from exc
        self.model = model
        conf = model.conf
        self.k_a, self.left, self.right = int(conf["window"]), int(conf["left"]), int(conf["right"])
        self.k_vb, self.stride = int(conf["k_vb"]), int(conf["stride"])
        self.n_aam, self.hop = int(conf["n_aam"]), int(conf["hop"])
        self.sr = int(conf["sample_rate"])
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(Path(onnx_path)), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime's own exception types: truncated, not ONNX, unsupported
            text = " ".join(str(exc).split())
            reason = ("truncated or not ONNX: it does not parse" if "protobuf" in text.lower() else text[:160])
            raise ValueError(f"{onnx_path} is not a readable ONNX model ({reason})") from None
        inp = self.session.get_inputs()[0]
        want = [1, self.k_a, int(conf["n_ceps"])]
        if list(inp.shape) != want:
            raise ValueError(f"{onnx_path}: the graph takes {inp.shape}, this model's windows are {want}: "
                             "the .onnx is not the export of this .avm")
        self._in_name = inp.name
        self.front = StreamingMfcc(MfccConfig(conf, model.sections.norm_mean, model.sections.norm_inv_std))
        self.silence = self.front.cfg.silence()
        self.reset()

    def reset(self) -> None:
        self.front.reset()
        self._feats = np.zeros((0, self.front.cfg.n_ceps))  # MFCC frames from index self._feat_start
        self._feat_start = 0
        self._n_model = 0
        self._next_window = -(self.k_vb // 2)
        self._acc: dict[int, np.ndarray] = {}  # output frame -> sum of predictions so far
        self._next_out = 0

    def _frame_rows(self, first: int, last: int) -> np.ndarray:
        """Features of MFCC frames first .. last (silence for negative ones)."""
        rows = np.empty((last - first + 1, self._feats.shape[1]))
        for k, i in enumerate(range(first, last + 1)):
            rows[k] = self.silence if i < 0 else self._feats[i - self._feat_start]
        return rows

    def _run_windows(self) -> list[int]:
        """Run every window whose frames exist; returns the output frames completed."""
        done = []
        half = self.k_vb // 2
        n_mfcc = self.front.n_frames
        while self._next_window * self.stride + self.right < n_mfcc:
            w = self._next_window
            c = w * self.stride
            x = self._frame_rows(c - self.left, c + self.right).astype(np.float32)[None]
            y = self.session.run(None, {self._in_name: x})[0][0].astype(np.float64)  # (K_VB, D_V)
            for k in range(self.k_vb):
                n = w + k - half
                if n >= 0:
                    self._acc[n] = self._acc.get(n, 0.0) + y[k]
            self._next_window += 1
            if w - half >= 0:
                done.append(w - half)
        # MFCC frames that no later window needs.
        oldest = self._next_window * self.stride - self.left
        drop = min(max(0, oldest - self._feat_start), len(self._feats))
        if drop:
            self._feats = self._feats[drop:]
            self._feat_start += drop
        return done

    def _emit(self, upto: int | None = None) -> Frames:
        idx = []
        vecs = []
        while self._next_out in self._acc and self._next_out < self._next_window - self.k_vb // 2:
            if upto is not None and self._next_out >= upto:
                break
            vecs.append(self._acc.pop(self._next_out) / self.k_vb)
            idx.append(self._next_out)
            self._next_out += 1
        if not idx:
            return Frames.empty(self.n_aam, self.model.n_landmarks)
        aam = np.stack(vecs)
        lm, ctl = synthesize(self.model, aam)
        index = np.asarray(idx, dtype=np.int64)
        time_s = index * (self.stride * self.hop) / self.sr
        return Frames(index, time_s, aam.astype(np.float32), lm, ctl)

    def process(self, x: np.ndarray) -> Frames:
        self._n_model += len(x)
        feats = self.front.push(x)
        if len(feats):
            self._feats = np.concatenate([self._feats, feats])
        self._run_windows()
        return self._emit()

    def flush(self) -> Frames:
        """Zeros until frame ceil(n_model / (s*H)) - 1 is out (section 7)."""
        n_out = -(-self._n_model // (self.stride * self.hop))
        if n_out == 0 or self._next_out >= n_out:
            return Frames.empty(self.n_aam, self.model.n_landmarks)
        last_window = n_out - 1 + self.k_vb // 2
        last_mfcc = last_window * self.stride + self.right
        need = last_mfcc * self.hop + self.front.cfg.frame_len // 2  # samples in all
        pad = max(0, need - self.front.n_samples)
        n_model = self._n_model
        parts = [self.process(np.zeros(pad))]
        self._n_model = n_model
        parts.append(self._emit(upto=n_out))
        out = Frames.concatenate(parts, self.n_aam, self.model.n_landmarks)
        return out[out.index < n_out]
