#!/usr/bin/env python3
"""Generate libavanim/src/gate_lut.c: the sigmoid table of the int8 LSTM.

    .venv/bin/python libavanim/tools/gen_gate_lut.py > libavanim/src/gate_lut.c

An int8 model's gate functions (docs/inference.md section 4, nnet.c's
``sigmoid_q`` and ``tanh_q``) are one line per segment of a table, in
float32:

    v <- clamp(v, -12, 12)          v < 12 ? v : 12, then v > -12 ? v : -12
                                    (NaN goes to 12)
    i  = (int32)((v + 12) * 32)     0 .. 768 (v + 12 rounded, then truncated)
    sigma(v) = A[i] + v * B[i]      (one product, one sum)
    tanh(v)  = (s + s) - 1,  s = sigma(v + v)

Segment i holds the floats v with (v + 12) * 32 in [i, i + 1), about
[i/32 - 12, (i+1)/32 - 12); i = 768 only v = 12 (and the floats just below
it whose v + 12 rounds to 24). Each A, B is the line of least maximum error
against sigma on the segment's floats (the chord's slope, moved by half the
largest gap), computed in float64 and rounded to float32; where that line
would leave [2^-17, 1 - 2^-17] the segment is that constant instead (all of
v <= -11.78 and v >= 11.78). So sigma stays within [2^-17, 1 - 2^-17] and
tanh within [-1 + 2^-16, 1 - 2^-16]: |o tanh c'| <= (1 - 2^-17)(1 - 2^-16),
which Q15 rounds to at most 32767 without a clip. The table is stored as
the pairs (A[i], B[i]), so one address computation gives both.

The header comment of the output carries the errors of the float32
functions against sigma and tanh in float64, measured here on the first and
last float of every segment and their neighbours, a stride through all other
floats of [-13, 13] and the specials (mcu/tools/gate_accuracy.c measures them
again in C). The output is deterministic and names no library version:
rerunning it must give the committed file byte for byte
(tests/python/test_gate_lut.py).
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ctable  # noqa: E402

STEPS = 32               # segments per unit of v
LIMIT = 12               # v is clamped to [-LIMIT, LIMIT]
N = 2 * STEPS * LIMIT    # 768: i runs over 0 .. N
LO = 2.0 ** -17          # sigma's least value
HI = 1.0 - 2.0 ** -17    # and greatest
SIGMA_BOUND = 2.0 ** -16
TANH_BOUND = 2.0 ** -15
SAMPLES = 4096           # points per segment for the fit
F32 = np.float32


def sigma64(x):
    x = np.asarray(x, np.float64)
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def index(v):
    """The C index of float32 inputs v (already clamped)."""
    v = np.asarray(v, F32)
    return ((v + F32(LIMIT)) * F32(STEPS)).astype(np.int32)


def _key(v):
    """float32 -> int64 in the order of the floats (-0 before +0)."""
    b = np.asarray(v, F32).view(np.uint32).astype(np.int64)
    return np.where(b >= 2 ** 31, -(b - 2 ** 31) - 1, b)


def _unkey(k):
    k = np.asarray(k, np.int64)
    b = np.where(k < 0, -(k + 1) + 2 ** 31, k)
    return b.astype(np.uint32).view(F32)


def segment_ends():
    """first[i], last[i]: the least and the greatest float32 of segment i."""
    first = np.empty(N + 1, F32)
    first[0] = F32(-LIMIT)
    lo = _key((np.arange(1, N + 1) / STEPS - LIMIT - 1e-3).astype(F32))
    hi = _key((np.arange(1, N + 1) / STEPS - LIMIT + 1e-3).astype(F32))
    want = np.arange(1, N + 1)
    while np.any(hi - lo > 1):   # least key with index >= i
        mid = (lo + hi) // 2
        ok = index(np.minimum(_unkey(mid), F32(LIMIT))) >= want
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid)
    first[1:] = _unkey(hi)
    last = np.empty(N + 1, F32)
    last[:-1] = _unkey(_key(first[1:]) - 1)
    last[N] = F32(LIMIT)
    assert np.all(index(first) == np.arange(N + 1)) and np.all(index(last) == np.arange(N + 1))
    return first, last


def line(a, b, v):
    """A + v B in float32, as the C code evaluates it."""
    v = np.asarray(v, F32)
    return (F32(a) + v * F32(b)).astype(F32)


def design():
    """The table: float32 pairs (A[i], B[i]), i = 0 .. N."""
    first, last = segment_ends()
    lut = np.zeros((N + 1, 2), F32)
    for i in range(N + 1):
        lo, hi = float(first[i]), float(last[i])
        if hi > lo:
            x = np.linspace(lo, hi, SAMPLES + 1)
            g = sigma64(x)
            b = (g[-1] - g[0]) / (hi - lo)
            r = g - b * x
            a = 0.5 * (r.max() + r.min())
        else:
            a, b = float(sigma64(lo)), 0.0
        a32, b32 = F32(a), F32(b)
        ends = line(a32, b32, np.array([first[i], last[i]], F32))
        if ends.min() < F32(LO) or ends.max() > F32(HI):
            a32, b32 = (F32(LO) if a < 0.5 else F32(HI)), F32(0.0)
        lut[i] = (a32, b32)
    assert lut[0, 0] == F32(LO) and lut[0, 1] == 0 and lut[N, 0] == F32(HI) and lut[N, 1] == 0
    return lut.reshape(-1)


def sigmoid_lut(lut, v):
    """The C function, in float32 numpy operations (qreference.py has the same)."""
    v = np.asarray(v, F32)
    v = np.where(v < F32(LIMIT), v, F32(LIMIT)).astype(F32)
    v = np.where(v > F32(-LIMIT), v, F32(-LIMIT)).astype(F32)
    k = 2 * index(v).astype(np.int64)
    return (lut[k] + v * lut[k + 1]).astype(F32)


def tanh_lut(lut, v):
    v = np.asarray(v, F32)
    with np.errstate(over="ignore"):
        s = sigmoid_lut(lut, v + v)
    return ((s + s) - F32(1.0)).astype(F32)


def probe_points():
    """float32 test inputs: the first and last float of every segment and
    their neighbours (a line's error peaks at the ends and at its tangent
    point), the same for tanh (v / 2), a stride through all floats of
    [-13, 13] and the special values."""
    first, last = segment_ends()
    ends = np.concatenate([first, last])
    halves = np.concatenate([first, last]).astype(np.float64) / 2.0
    ends = np.concatenate([ends, halves.astype(F32)])
    near = [_unkey(_key(ends) + d) for d in range(-3, 4)]
    top = int(np.array(13.0, F32).view(np.uint32))
    pos = np.arange(0, top, 97, dtype=np.uint32).view(F32)
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 3.4e38, -3.4e38, 1e-45, -1e-45, 1e30, -1e30],
                       F32)
    pts = np.concatenate(near + [pos, -pos, special]).astype(F32)
    return pts[np.isfinite(pts)], special


def measure(lut):
    pts, special = probe_points()
    x = pts.astype(np.float64)
    s = sigmoid_lut(lut, pts).astype(np.float64)
    t = tanh_lut(lut, pts).astype(np.float64)
    es, et = np.abs(s - sigma64(x)), np.abs(t - np.tanh(x))
    ks, kt = int(np.argmax(es)), int(np.argmax(et))
    out = {
        "points": len(pts),
        "sigma_err": float(es[ks]), "sigma_at": float(pts[ks]),
        "tanh_err": float(et[kt]), "tanh_at": float(pts[kt]),
        "sigma_range": (float(s.min()), float(s.max())),
        "tanh_range": (float(t.min()), float(t.max())),
    }
    # the largest step down between neighbouring inputs (a line per segment
    # is not continuous: where two lines meet, the step is within the error)
    order = np.argsort(x, kind="stable")
    out["sigma_drop"] = float(max(0.0, -np.min(np.diff(s[order]))))
    out["tanh_drop"] = float(max(0.0, -np.min(np.diff(t[order]))))
    out["special"] = [(float(v), float(a), float(b)) for v, a, b in
                      zip(special, sigmoid_lut(lut, special), tanh_lut(lut, special))]
    return out


def check(m):
    if not (m["sigma_err"] <= SIGMA_BOUND and m["tanh_err"] <= TANH_BOUND):
        sys.exit("gen_gate_lut: error over its bound: %r" % m)
    if not (LO <= m["sigma_range"][0] and m["sigma_range"][1] <= HI
            and -1.0 + 2 * LO <= m["tanh_range"][0] and m["tanh_range"][1] <= 1.0 - 2 * LO):
        sys.exit("gen_gate_lut: values outside [2^-17, 1 - 2^-17]: %r" % m)



def render(lut):
    m = measure(lut)
    check(m)
    n_const = int(np.sum(lut[1::2] == 0))
    out = []
    out.append("/*")
    out.append(" * GENERATED by libavanim/tools/gen_gate_lut.py - do not edit. Regenerate with")
    out.append(" *   .venv/bin/python libavanim/tools/gen_gate_lut.py > libavanim/src/gate_lut.c")
    out.append(" *")
    out.append(" * av_gate_lut: the sigmoid of an int8 model's LSTM (docs/inference.md")
    out.append(" * section 4; nnet.c's sigmoid_q and tanh_q, the SIMD paths, qreference.py):")
    out.append(" *   v clamped to [-%d, %d] (NaN to %d), i = (int32)((v + %d) * %d) in 0 .. %d," %
               (LIMIT, LIMIT, LIMIT, LIMIT, STEPS, N))
    out.append(" *   sigma(v) = A[i] + v * B[i],  tanh(v) = (s + s) - 1 with s = sigma(v + v),")
    out.append(" * A[i] = av_gate_lut[2 i], B[i] = av_gate_lut[2 i + 1]: per segment of 1/%d" % STEPS)
    out.append(" * the line of least maximum error against sigma on its floats, fitted in")
    out.append(" * float64 and rounded to float32, or the constant 2^-17 or 1 - 2^-17 where")
    out.append(" * the line would leave [2^-17, 1 - 2^-17] (%d segments, v beyond +-11.78)." % n_const)
    out.append(" *")
    out.append(" * Measured (float32 evaluation against float64, %d inputs: the first and" % m["points"])
    out.append(" * last float of every segment and their neighbours, every 97th float of")
    out.append(" * [-13, 13], the specials):")
    out.append(" *   |sigma - sigmoid| <= %.3e (at v = %.9g; bound 2^-16 = %.3e)" %
               (m["sigma_err"], m["sigma_at"], SIGMA_BOUND))
    out.append(" *   |tanh - tanh|     <= %.3e (at v = %.9g; bound 2^-15 = %.3e)" %
               (m["tanh_err"], m["tanh_at"], TANH_BOUND))
    out.append(" *   sigma in [%.9g, %.9g], tanh in [%.9g, %.9g]" %
               (m["sigma_range"] + m["tanh_range"]))
    out.append(" *   largest step down where two segments meet: %.2e (sigma), %.2e (tanh)" %
               (m["sigma_drop"], m["tanh_drop"]))
    out.append(" *   +-inf: sigma 1 - 2^-17 / 2^-17, tanh +-(1 - 2^-16); NaN: as +inf")
    out.append(" */")
    out.append('#include "gates.h"')
    out.append("")
    out.append("const float av_gate_lut[AV_GATE_LUT_LEN] = {")
    out += ctable.c_rows(lut.reshape(-1), per_line=4, group=2)  # two (A, B) pairs a line
    out.append("};")
    return "\n".join(out) + "\n"


def main():
    ctable.main(__doc__.splitlines()[0], lambda: render(design()))


if __name__ == "__main__":
    main()
