"""Audio in to packet out, measured end to end: `avanim live` on a sound file
paced as a microphone, with a VMC receiver on the loopback UDP socket and a
servo board on a pseudo-terminal reading what arrives.

    .venv/bin/python tools/live_latency.py [--model M.avm] [--clip FILE] [--block-ms 20] [--json out.json]

Three latencies per frame, each from the moment the audio the frame depicts
was heard (the file is handed over in blocks of --block-ms, each once it
"has been heard"):

- ``stdout``: the frame's JSON line written (its own ``latency_ms``);
- ``osc``: the frame's OSC bundle received on 127.0.0.1 (the receiver's
  clock, CLOCK_MONOTONIC, against the moment of hearing that the JSON line
  gives: its arrival here less its latency_ms);
- ``pty``: the frame's Maestro targets received on the pty's other side (8
  bytes: mouth_open and jaw_open, ``Set Target`` 0x84 twice), matched to
  the JSON lines in order. A frame the controller's pacing skips as late has
  no bytes; they are matched by their values.

The figures are the median and the 95th percentile over the frames of the
clip, less its last look-ahead (made by the flush at the file's end, not
by hearing). Only 127.0.0.1 is ever sent to.
"""
from __future__ import annotations

import argparse
import json
import os
import select
import socket
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
AVANIM = ROOT / ".venv" / "bin" / "avanim"
DEFAULT_CLIP = ROOT.parent / "shared" / "data" / "grid-s1" / "audio" / "bbaf2n.flac"


def _osc_bundles(sock: socket.socket, stop: threading.Event, out: list[float]) -> None:
    while not stop.is_set():
        if select.select([sock], [], [], 0.05)[0]:
            data, _ = sock.recvfrom(65536)
            if data.startswith(b"#bundle"):
                out.append(time.monotonic())


def _pty_frames(fd: int, stop: threading.Event, out: list[tuple[float, bytes]]) -> None:
    buf = bytearray()
    while not stop.is_set():
        if select.select([fd], [], [], 0.05)[0]:
            try:
                buf.extend(os.read(fd, 65536))
            except OSError:
                return
            now = time.monotonic()
            while len(buf) >= 8:
                out.append((now, bytes(buf[:8])))
                del buf[:8]


def measure(model: Path | None, clip: Path, block_ms: float) -> dict:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    port = rx.getsockname()[1]
    master, slave = os.openpty()
    tty.setraw(slave)
    stop = threading.Event()
    osc: list[float] = []
    pty: list[tuple[float, bytes]] = []
    threads = [threading.Thread(target=_osc_bundles, args=(rx, stop, osc), daemon=True),
               threading.Thread(target=_pty_frames, args=(master, stop, pty), daemon=True)]
    for th in threads:
        th.start()
    cmd = [str(AVANIM), "live", str(clip), "--stdout", "--osc", f"127.0.0.1:{port}", "--port", os.ttyname(slave),
           "--protocol", "maestro", "--block-ms", f"{block_ms:g}", "--report-every", "0"]
    if model:
        cmd += ["--model", str(model)]
    lines: list[tuple[float, dict]] = []
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append((time.monotonic(), json.loads(line)))
    err = proc.stderr.read() if proc.stderr else ""
    proc.wait()
    time.sleep(0.2)
    stop.set()
    for th in threads:
        th.join()
    os.close(master)
    os.close(slave)
    rx.close()
    if proc.returncode != 0:
        raise SystemExit(f"avanim live failed ({proc.returncode}): {err.strip()}")
    import re

    m = re.search(r"look-ahead ([0-9.]+) ms", err)
    look = float(m.group(1)) if m else None
    heard = np.array([t - o["latency_ms"] / 1000.0 for t, o in lines])
    lat = {"stdout": np.array([o["latency_ms"] for _, o in lines])}
    if len(osc) == len(lines):
        lat["osc"] = (np.array(osc) - heard) * 1000.0
    # pty: frames in order, each the first JSON frame at or after the last match whose
    # bytes the controller would write; the Maestro bytes of a frame are what the
    # package encodes, so they are taken from a dry run of the same file
    dry = subprocess.run([str(AVANIM), "stream", str(clip), "--protocol", "maestro", "--dry-run"]
                         + (["--model", str(model)] if model else []), capture_output=True, text=True, env=env)
    want = []
    for line in dry.stdout.splitlines():  # "  0.212  84 00 20 1f 84 02 00 20": seconds, then the bytes
        parts = line.split()
        if len(parts) == 9 and all(len(x) == 2 for x in parts[1:]):
            want.append(bytes.fromhex("".join(parts[1:])))
    pl = []
    j = 0
    for t, b in pty:
        while j < len(want) and want[j] != b:
            j += 1
        if j < len(heard):
            pl.append((t - heard[j]) * 1000.0)
            j += 1
    if pl:
        lat["pty"] = np.array(pl)
    end = max(o["time_s"] for _, o in lines)
    keep = np.array([o["time_s"] <= end - (look or 0) / 1000.0 for _, o in lines])
    out = {"model": str(model) if model else "package default", "clip": str(clip), "block_ms": block_ms,
           "lookahead_ms": look, "frames": len(lines), "osc_bundles": len(osc), "pty_frames": len(pty)}
    for k, v in lat.items():
        v = v[keep[:len(v)]] if len(v) == len(keep) else v
        out[k] = {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95)), "n": int(len(v))}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--clip", type=Path, default=DEFAULT_CLIP)
    ap.add_argument("--block-ms", type=float, default=20.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    res = measure(args.model, args.clip, args.block_ms)
    for k in ("stdout", "osc", "pty"):
        if k in res:
            print(f"live latency model={Path(res['model']).name} output={k} median_ms={res[k]['median_ms']:.1f} "
                  f"p95_ms={res[k]['p95_ms']:.1f} n={res[k]['n']} lookahead_ms={res['lookahead_ms']} "
                  f"block_ms={res['block_ms']:g}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
