"""Shared fixtures of the Python tests.

- ``training/`` goes on ``sys.path`` (``make test-py`` also sets PYTHONPATH),
  and in front of it the avanim package as pip installs it
  (:mod:`pkg_install`), before any test module is imported;
- the installed package: ``avanim_install`` (its folder), ``avanim_pkg``
  (the ``avanim`` module imported from there), ``cli_env`` (the environment
  for ``python -m avanim`` in a subprocess, see :func:`pkgtools.run_cli`),
  ``models`` (small random models and broken copies, a
  :class:`pkgtools.ModelSet`);
- ``c_tools``: builds the sanitizer builds of ``mfcc_dump`` and
  ``avanim_run`` once per session with make. A tool whose C source is not in
  the tree is skipped with the reason; a build that fails makes the tests
  that need it FAIL;
- speech: English sentences synthesised with espeak-ng (or flite) at 16 kHz,
  and real recordings from ``../shared/data`` (GRID s1, FSDD, speechocean762);
- ``measurements``: numbers the tests measure (tolerances met, streaming vs
  exact departure, int8 error), printed in the terminal summary.
"""

from __future__ import annotations

import os

# Tests run many small matrix products; threaded BLAS only adds contention
# on a small machine. Must be set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from types import ModuleType  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import pkg_install  # noqa: E402
import pkgtools  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
if str(REPO / "training") not in sys.path:
    sys.path.insert(0, str(REPO / "training"))
try:
    AVANIM_INSTALL = pkg_install.install()
except pkg_install.InstallError as e:
    pytest.exit(str(e), returncode=1)
if str(AVANIM_INSTALL) not in sys.path:
    sys.path.insert(0, str(AVANIM_INSTALL))
# subprocesses (python -m avanim..., training modules, torchrun) see the same package
os.environ["PYTHONPATH"] = os.pathsep.join(
    dict.fromkeys([str(AVANIM_INSTALL), str(REPO / "training"),
                   *(p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p)]))

DATA = Path(os.environ.get("AVANIM_DATA", REPO.parent / "shared" / "data"))

SENTENCES = (
    "The birch canoe slid on the smooth planks.",
    "Please call Stella, and ask her to bring these things with her from the store.",
    "Bob may buy a map of the moon for five pounds.",
)

# ------------------------------------------------- the installed package


@pytest.fixture(scope="session")
def avanim_install() -> Path:
    """The folder the package was installed into (pip's --target)."""
    return AVANIM_INSTALL


@pytest.fixture(scope="session")
def avanim_pkg(avanim_install: Path) -> ModuleType:
    """The ``avanim`` module, imported from the installed package."""
    if str(avanim_install) not in sys.path:
        sys.path.insert(0, str(avanim_install))
    loaded = sys.modules.get("avanim")
    if loaded is not None and not Path(loaded.__file__).resolve().is_relative_to(avanim_install.resolve()):
        for name in [m for m in sys.modules if m == "avanim" or m.startswith("avanim.")]:
            del sys.modules[name]  # an avanim from elsewhere (e.g. .venv after make demo)
    import avanim

    assert Path(avanim.__file__).resolve().is_relative_to(avanim_install.resolve()), avanim.__file__
    return avanim


@pytest.fixture(scope="session")
def cli_env(avanim_install: Path) -> dict[str, str]:
    """Environment for running ``python -m avanim`` in a subprocess."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(avanim_install), str(REPO / "training")])
    env.pop("AVANIM_DEBUG", None)
    return env


@pytest.fixture(scope="session")
def models(tmp_path_factory: pytest.TempPathFactory) -> pkgtools.ModelSet:
    """Small random models (float, int8, their ONNX exports) and broken
    copies (:func:`pkgtools.make_models`)."""
    return pkgtools.make_models(tmp_path_factory.mktemp("models"))


# --------------------------------------------------------------- C tools


@dataclass(frozen=True)
class CTool:
    target: str   # make target, relative to the repository
    sources: tuple[str, ...]  # C files whose absence means "not written yet"


C_TOOLS = {
    "mfcc_dump": CTool("build/san/mfcc_dump", ("tests/c/mfcc_dump.c",)),
    "avanim_run": CTool("build/san/tools/avanim_run", ("libavanim/tools/avanim_run.c",)),
    "avanim_pieces": CTool("build/san/tools/avanim_pieces", ("libavanim/tools/avanim_pieces.c",)),
}

_build_results: dict[str, Path | str] = {}


def _build(name: str) -> Path:
    """Build one tool with make (once per session); skip if its sources are
    missing, fail (pytest.fail) if the build fails."""
    tool = C_TOOLS[name]
    missing = [s for s in tool.sources if not (REPO / s).exists()]
    if not list((REPO / "libavanim" / "src").glob("*.c")):
        missing.append("libavanim/src/*.c")
    if missing:
        pytest.skip(f"C sources not in the tree yet: {', '.join(missing)}")
    if name not in _build_results:
        proc = subprocess.run(["make", "-s", tool.target], cwd=REPO, capture_output=True, text=True)
        if proc.returncode != 0:
            _build_results[name] = f"make -s {tool.target} failed:\n{proc.stdout[-3000:]}{proc.stderr[-3000:]}"
        else:
            _build_results[name] = REPO / tool.target
    result = _build_results[name]
    if isinstance(result, str):
        pytest.fail(result, pytrace=False)
    return result


@pytest.fixture(scope="session")
def mfcc_dump() -> Path:
    """Path of the built ``build/san/mfcc_dump``."""
    return _build("mfcc_dump")


@pytest.fixture(scope="session")
def avanim_run() -> Path:
    """Path of the built ``build/san/tools/avanim_run``."""
    return _build("avanim_run")


@pytest.fixture(scope="session")
def avanim_pieces() -> Path:
    """Path of the built ``build/san/tools/avanim_pieces``."""
    return _build("avanim_pieces")


# ------------------------------------------------------------ speech data


def _resample(x: np.ndarray, rate: int, target: int) -> np.ndarray:
    from math import gcd

    import scipy.signal

    if rate == target:
        return x
    g = gcd(rate, target)
    return scipy.signal.resample_poly(x, target // g, rate // g)


def _as_f32(x: np.ndarray) -> np.ndarray:
    """Float32 mono in [-1, 1] (peak-limited to 0.95 if it overshoots)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 2:
        x = x.mean(axis=1)
    peak = np.max(np.abs(x)) if x.size else 0.0
    if peak > 0.95:
        x = x * (0.95 / peak)
    return x.astype(np.float32)


@pytest.fixture(scope="session")
def espeak_speech(tmp_path_factory: pytest.TempPathFactory) -> np.ndarray:
    """Three English sentences from espeak-ng (flite if espeak-ng is absent),
    with a short pause between them, at 16 kHz, float32."""
    import soundfile as sf

    tmp = tmp_path_factory.mktemp("tts")
    pieces = []
    for k, text in enumerate(SENTENCES):
        wav = tmp / f"s{k}.wav"
        if shutil.which("espeak-ng"):
            cmd = ["espeak-ng", "-v", "en-us", "-s", "165", "-w", str(wav), text]
        elif shutil.which("flite"):
            cmd = ["flite", "-t", text, "-o", str(wav)]
        else:
            pytest.skip("neither espeak-ng nor flite is installed")
        subprocess.run(cmd, check=True, capture_output=True)
        x, rate = sf.read(wav, dtype="float64")
        pieces += [_resample(x, rate, 16000), np.zeros(1600)]
    return _as_f32(np.concatenate(pieces))


def _data_file(*parts: str) -> Path:
    path = DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"data file {path} not present (set AVANIM_DATA)")
    return path


@pytest.fixture(scope="session")
def grid_sentence() -> np.ndarray:
    """A GRID s1 sentence (real speech, male, 16 kHz), float32."""
    import soundfile as sf

    x, rate = sf.read(_data_file("grid-s1", "audio", "bbaf2n.flac"), dtype="float64")
    assert rate == 16000
    return _as_f32(x)


@pytest.fixture(scope="session")
def fsdd_digit() -> np.ndarray:
    """An FSDD spoken digit (8 kHz recording) resampled to 16 kHz, float32."""
    import soundfile as sf

    x, rate = sf.read(_data_file("fsdd", "recordings", "7_jackson_0.wav"), dtype="float64")
    return _as_f32(_resample(x, rate, 16000))


@pytest.fixture(scope="session")
def fsdd_digit_8k() -> np.ndarray:
    """The same FSDD digit at its own 8 kHz, float32."""
    import soundfile as sf

    x, rate = sf.read(_data_file("fsdd", "recordings", "7_jackson_0.wav"), dtype="float64")
    assert rate == 8000
    return _as_f32(x)


@pytest.fixture(scope="session")
def speechocean_sentence() -> np.ndarray:
    """A speechocean762 sentence (non-native English, 16 kHz Opus), float32."""
    import soundfile as sf

    x, rate = sf.read(_data_file("speechocean762", "audio", "000010011.ogg"), dtype="float64")
    return _as_f32(_resample(x, rate, 16000))


@pytest.fixture(scope="session")
def noise_16k() -> np.ndarray:
    """2 s of white noise at 16 kHz (seeded), float32."""
    return (0.1 * np.random.default_rng(1234).standard_normal(32000)).astype(np.float32)


# ----------------------------------------------------------- measurements

_MEASUREMENTS: dict[str, Any] = {}


@pytest.fixture(scope="session")
def measurements() -> dict[str, Any]:
    """Numbers to report: ``measurements[name] = value`` shows up in the
    terminal summary."""
    return _MEASUREMENTS


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if not _MEASUREMENTS:
        return
    terminalreporter.section("avanim measurements")
    for key in sorted(_MEASUREMENTS):
        value = _MEASUREMENTS[key]
        text = f"{value:.3e}" if isinstance(value, float) else str(value)
        terminalreporter.write_line(f"{key}: {text}")
