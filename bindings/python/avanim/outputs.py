"""Output files that appear only when complete: each is written under a
temporary name beside its destination and renamed at the end; on failure
the temporary files are deleted, so a half-written file never stands
where a finished one should."""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from pathlib import Path
from typing import IO

import numpy as np

from .frames import Frames, csv_columns

__all__ = ["AtomicOutputs", "CsvWriter"]


_WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EROFS, errno.EFBIG, errno.EPIPE}


def output_path(path: str | os.PathLike) -> Path:
    """The path an output goes to: ``-`` is standard output."""
    return Path("/dev/stdout") if os.fspath(path) == "-" else Path(path)


def is_special(path: str | os.PathLike) -> bool:
    """True for an existing output that is not a regular file or a folder
    (a terminal, a pipe, /dev/stdout, /dev/null): written in place."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


class AtomicOutputs:
    """``with AtomicOutputs() as out: tmp = out.add(path)``: write to ``tmp``;
    all files are renamed into place when the block ends without an
    exception, and all deleted when it raises. A destination that is not a
    regular file (``-`` or /dev/stdout, a pipe, a device) is written
    directly: nothing is ever renamed over it. A symbolic link is kept: its
    target is replaced."""

    def __init__(self) -> None:
        self._files: list[tuple[Path, Path, Path]] = []  # temporary, real destination, as the user named it

    def add(self, path: str | os.PathLike) -> Path:
        user = Path(path)
        dest = output_path(path)
        if dest.is_dir():
            raise IsADirectoryError(f"output {user} is a folder")
        if is_special(dest):
            return dest
        dest = Path(os.path.realpath(dest))
        if not dest.parent.is_dir():
            raise FileNotFoundError(f"folder {user.parent} of output {user} does not exist")
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".part" + dest.suffix, dir=dest.parent)
        os.close(fd)
        self._files.append((Path(tmp), dest, user))
        return Path(tmp)

    def explain(self, exc: BaseException) -> str:
        """The message of an error met while writing, with the user's paths
        in place of the temporary names (and the outputs named if it names
        no file)."""
        text = str(exc) or type(exc).__name__
        named = False
        for tmp, dest, user in self._files:
            if str(tmp) in text:
                text, named = text.replace(str(tmp), str(user)), True
            elif str(user) in text or str(dest) in text:
                named = True
        writing = isinstance(exc, OSError) and exc.errno in _WRITE_ERRNOS
        if not named and self._files and (writing or not isinstance(exc, OSError)):
            text = f"writing {', '.join(str(u) for _, _, u in self._files)}: {text}"
        return text

    def commit(self) -> None:
        umask = os.umask(0)
        os.umask(umask)
        try:
            for tmp, dest, _ in self._files:
                os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the usual permissions
                os.replace(tmp, dest)
        except OSError as exc:
            text = self.explain(exc)
            self.discard()
            raise OSError(text) from None
        self._files = []

    def discard(self) -> None:
        for tmp, _, _ in self._files:
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
        self._files = []

    def __enter__(self) -> "AtomicOutputs":
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


class CsvWriter:
    """Frames to CSV: ``time_s, mouth_open, mouth_width, jaw_open, aam_*, lm_*_x, lm_*_y``."""

    def __init__(self, fh: IO[str], n_aam: int, n_landmarks: int):
        self.fh = fh
        self.n_cols = 4 + n_aam + 2 * n_landmarks
        fh.write(",".join(csv_columns(n_aam, n_landmarks)) + "\n")
        self._fmt = ",".join(["%.6f"] + ["%.6g"] * (self.n_cols - 1))
        self.rows = 0

    def write(self, frames: Frames) -> None:
        if len(frames):
            np.savetxt(self.fh, frames.table(), fmt=self._fmt)
            self.rows += len(frames)
