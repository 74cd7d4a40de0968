"""Sound files in blocks: soundfile (libsndfile) reads WAV, FLAC, OGG...,
of any sample format (8/16/24/32-bit integer, float), any channel count."""

from __future__ import annotations

import os
import stat
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .errors import AudioError

__all__ = ["AudioReader", "read_audio", "wav_declared_frames"]


def wav_declared_frames(path: str | os.PathLike) -> int | None:
    """Sample frames the header of a RIFF/WAVE file promises (its ``data``
    chunk size over the block size), or None when the file is not a plain
    WAV or the size is a streaming placeholder (0 or 0xFFFFFFFF). Reads
    only the chunk headers before the data."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(12)
            if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
                return None
            block_align = 0
            for _ in range(64):  # chunks before "data": fmt, LIST, fact, ...
                hdr = fh.read(8)
                if len(hdr) < 8:
                    return None
                cid, size = hdr[:4], struct.unpack("<I", hdr[4:])[0]
                if cid == b"fmt ":
                    fmt = fh.read(size + (size & 1))
                    if len(fmt) < 14:
                        return None
                    block_align = struct.unpack_from("<H", fmt, 12)[0]
                elif cid == b"data":
                    if block_align <= 0 or size in (0, 0xFFFFFFFF):
                        return None
                    return size // block_align
                else:
                    fh.seek(size + (size & 1), os.SEEK_CUR)
    except OSError:
        return None
    return None


class AudioReader:
    """An open sound file: ``sample_rate``, ``channels``, ``n_samples``,
    ``duration_s``; :meth:`blocks` yields mono float32 blocks (channels
    averaged). Missing, empty or unreadable files raise at construction:
    FileNotFoundError or :class:`AudioError`, with the path in the message."""

    def __init__(self, path: str | os.PathLike):
        import soundfile as sf

        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"audio file {self.path} does not exist")
        if self.path.is_dir():
            raise AudioError(f"{self.path} is a folder, not an audio file")
        mode = self.path.stat().st_mode
        if not stat.S_ISREG(mode):
            kind = ("a pipe (FIFO)" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else
                    "a terminal or character device" if stat.S_ISCHR(mode) else
                    "a block device" if stat.S_ISBLK(mode) else "not a regular file")
            raise AudioError(f"audio input {self.path} is {kind}: the input must be a seekable sound file "
                             "(it is read more than once); save the stream to a file first (... > talk.wav)")
        if self.path.stat().st_size == 0:
            raise AudioError(f"audio file {self.path} is empty (0 bytes)")
        try:
            self._file = sf.SoundFile(str(self.path))
        except (RuntimeError, sf.SoundFileError) as exc:  # LibsndfileError is a RuntimeError
            reason = str(exc).split(":")[-1].strip() or "unknown format"
            raise AudioError(f"{self.path} is not a readable audio file ({reason})") from None
        self.sample_rate = int(self._file.samplerate)
        self.channels = int(self._file.channels)
        self.n_samples = int(self._file.frames)
        self.subtype = str(self._file.subtype)
        if self.n_samples <= 0:
            self._file.close()
            raise AudioError(f"audio file {self.path} holds no samples")
        #: Sample frames the header promises beyond those in the file (a
        #: truncated WAV: libsndfile reads what is there), else 0.
        declared = wav_declared_frames(self.path) if self.subtype.startswith(("PCM", "FLOAT", "DOUBLE")) else None
        self.missing_samples = max(0, declared - self.n_samples) if declared else 0

    def truncation(self) -> str | None:
        """A sentence when the file ends before its header says, else None."""
        if not self.missing_samples:
            return None
        sr = self.sample_rate
        return (f"{self.path} ends after {self.n_samples / sr:.2f} s of audio but its header says "
                f"{(self.n_samples + self.missing_samples) / sr:.2f} s (a truncated file?)")

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate

    def blocks(self, size: int) -> Iterator[np.ndarray]:
        for block in self._file.blocks(blocksize=size, dtype="float32", always_2d=True):
            if block.shape[1] == 1:
                yield np.ascontiguousarray(block[:, 0])
            else:
                yield block.mean(axis=1, dtype=np.float64).astype(np.float32)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "AudioReader":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_audio(path: str | os.PathLike) -> tuple[np.ndarray, int]:
    """A whole (short) file as mono float32 and its rate."""
    with AudioReader(path) as r:
        return np.concatenate(list(r.blocks(1 << 16))), r.sample_rate
