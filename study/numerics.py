"""Pinned CPU numerics: the instruction-set paths of torch, MKL, oneDNN, OpenBLAS and numpy, fixed to a baseline.

Each library picks its kernels from the CPU it finds when it loads: ATen its vectorized elementwise kernels (AVX2
or AVX-512), MKL its sgemm/sgemv kernels (with an AMD or Intel dispatch), OpenBLAS (numpy's BLAS) its core type,
numpy its SIMD loops. Two CPUs then compute different low bits and a run's files differ from the first update.
:data:`SETTINGS` are each library's documented switch, set to a path every x86-64 CPU with AVX2 has:

- ``ATEN_CPU_CAPABILITY=avx2``: ATen's AVX2 kernels, not its AVX-512 ones (its AVX2 float code uses no
  approximate rcp/rsqrt instructions, whose results differ between vendors);
- ``MKL_CBWR=AVX2``: MKL's conditional numerical reproducibility (fixed cache sizes, deterministic reductions) on
  its AVX2 branch, the same results on every Intel CPU with AVX2, AVX-512 ones included. MKL documents branches
  other than ``AUTO`` and ``COMPATIBLE`` for Intel CPUs only: on an AMD CPU it runs its ``AUTO`` branch instead
  (its verbose mode then reports ``CNR:AUTO``), so Intel against AMD stays to be checked. ``COMPATIBLE`` (SSE2,
  documented for both vendors) is not used: under it the lockstep group's batched products no longer give each
  member's own bits (a group's runs would differ from the same runs alone), and it is MKL's slowest branch;
- ``ONEDNN_MAX_CPU_ISA`` / ``DNNL_MAX_CPU_ISA=AVX2``: oneDNN's kernels (training creates no oneDNN primitive
  today; pinned so that one never changes the bytes unnoticed);
- ``OPENBLAS_CORETYPE=Haswell``: OpenBLAS's AVX2 kernels for numpy's BLAS;
- ``NPY_DISABLE_CPU_FEATURES``: numpy's AVX-512 dispatch targets off (its AVX2 ``X86_V3`` loops stay).

They take effect only when they are in the environment before the libraries load, so :func:`pin` runs at each
process entry (``python -m study``, the notebooks' first cell, the test session, each Ray task before it starts
its kernel) before numpy, torch or MuJoCo are imported, and child processes inherit them. Runs are pinned from
training-code version :data:`PINNED_FROM_VERSION`; ``STUDY_PIN_NUMERICS=1`` forces the pinned path at any version
(the cross-machine fixture), ``STUDY_PIN_NUMERICS=0`` never pins. :func:`require` refuses to train a pinned run in
a process whose libraries loaded before the pin; :func:`in_force` reads the settings back from the loaded
libraries for run.json.

This module imports nothing but the standard library at import time.
"""

from __future__ import annotations

import functools
import os
import platform
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

PINNED_FROM_VERSION = 3
"""The first training-code version whose runs train under :data:`SETTINGS`."""

FORCE_ENV = "STUDY_PIN_NUMERICS"
"""``1``: pin at any training-code version (what the cross-machine fixture is trained with); ``0``: never pin (the
benchmark's unpinned side; run.json then records ``pinned: false``)."""

SETTINGS: dict[str, str] = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_CBWR": "AVX2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "DNNL_MAX_CPU_ISA": "AVX2",
    "OPENBLAS_CORETYPE": "Haswell",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
}
"""The environment of a pinned process (values as the libraries document them)."""

LIBRARIES = ("numpy", "torch", "mujoco")
"""Libraries that read :data:`SETTINGS` (directly or through what they load) when they are imported."""


class NumericsError(RuntimeError):
    """A pinned run cannot train in this process: its libraries did not load under :data:`SETTINGS`."""


_late: tuple[str, ...] | None = None
"""The libraries already loaded when :func:`pin` ran in this process (None: it did not run or pinned nothing)."""


def wanted(version: int) -> bool:
    """Whether runs of training-code ``version`` train under :data:`SETTINGS`: from :data:`PINNED_FROM_VERSION`,
    unless ``STUDY_PIN_NUMERICS`` says ``1`` (always) or ``0`` (never)."""
    force = os.environ.get(FORCE_ENV, "")
    if force in ("0", "1"):
        return force == "1"
    return version >= PINNED_FROM_VERSION


def loaded_libraries() -> tuple[str, ...]:
    """Those of :data:`LIBRARIES` that this process has imported."""
    return tuple(name for name in LIBRARIES if name in sys.modules)


def pin(version: int | None = None) -> bool:
    """Put :data:`SETTINGS` into this process's environment when runs of ``version`` are pinned; True if it did.

    ``version`` defaults to the current ``TRAINING_CODE_VERSION``. Call it before numpy, torch or MuJoCo are
    imported: the libraries read the settings as they load. A pin after one of them loaded still sets the
    environment (processes started from here get it from their start) but :func:`require` then refuses to train
    in this process. At a version below :data:`PINNED_FROM_VERSION` (and without ``STUDY_PIN_NUMERICS=1``) the
    environment is left exactly as it was.
    """
    global _late
    if version is None:
        from study.config import TRAINING_CODE_VERSION  # imports neither numpy nor torch

        version = TRAINING_CODE_VERSION
    if not wanted(version):
        return False
    if _late is None:  # the first pin decides: a later call finds the libraries loaded by then
        _late = loaded_libraries()
    os.environ.update(SETTINGS)
    return True


def initial_environment() -> dict[str, str] | None:
    """The environment this process started with (``/proc/self/environ``), or None where it cannot be read."""
    try:
        raw = Path("/proc/self/environ").read_bytes()
    except OSError:
        return None
    out: dict[str, str] = {}
    for item in raw.split(b"\0"):
        key, sep, value = item.partition(b"=")
        if sep:
            out[key.decode(errors="replace")] = value.decode(errors="replace")
    return out


def mismatched(env: dict[str, str] | os._Environ[str]) -> dict[str, str | None]:
    """The entries of :data:`SETTINGS` that ``env`` lacks or holds with another value (name -> value there)."""
    return {k: env.get(k) for k, v in SETTINGS.items() if env.get(k) != v}


def pinned_before_load() -> bool:
    """Whether this process's libraries loaded under :data:`SETTINGS`: it started with them in its environment
    (inherited from the process that started it), or :func:`pin` ran here before any of :data:`LIBRARIES` loaded;
    and the environment still holds them."""
    if mismatched(os.environ):
        return False
    start = initial_environment()
    if start is not None and not mismatched(start):
        return True
    return _late == ()


def require(version: int) -> None:
    """Raise :class:`NumericsError` when a run of ``version`` is pinned and this process is not (see
    :func:`pinned_before_load`); nothing at an unpinned version."""
    if not wanted(version) or pinned_before_load():
        return
    changed = mismatched(os.environ)
    if changed:
        what = ", ".join(f"{k}={v!r}" for k, v in changed.items())
        problem = f"the environment does not hold the pinned settings ({what})"
    else:
        libs = ", ".join(_late or loaded_libraries()) or "numpy/torch/mujoco"
        problem = f"{libs} loaded before study.numerics.pin() ran, so they chose their kernels unpinned"
    why = f"training-code version {version} trains" if version >= PINNED_FROM_VERSION else f"{FORCE_ENV}=1 trains"
    raise NumericsError(
        f"{why} under pinned CPU numerics, but {problem}. Start the run with "
        "`python -m study ...`, or call `from study import numerics; numerics.pin()` as the very first lines of "
        "the script or notebook, before anything imports numpy, torch or mujoco, and restart the kernel"
    )


# -- what is in force, read back from the loaded libraries ----------------------------------------------------
def _cpuinfo(field: str) -> str:
    """The first value of ``field`` in /proc/cpuinfo, empty where there is none."""
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() == field:
                return value.strip()
    except OSError:
        pass
    return ""


def cpu_model() -> str:
    """The CPU's ``model name`` from /proc/cpuinfo (``platform.processor()`` where there is none)."""
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def cpu_vendor() -> str:
    """The CPU's ``vendor_id`` from /proc/cpuinfo (``GenuineIntel``, ``AuthenticAMD``), empty where there is none."""
    return _cpuinfo("vendor_id")


def cpu_flags() -> dict[str, bool]:
    """Whether the CPU reports AVX2, FMA and AVX-512F (the first ``flags`` line of /proc/cpuinfo)."""
    flags: set[str] = set()
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "flags":
                flags = set(value.split())
                break
    except OSError:
        pass
    return {name: name in flags for name in ("avx2", "fma", "avx512f")}


def _mkl_cnr() -> str | None:
    """MKL's conditional-numerical-reproducibility branch in force (``OFF``, ``AUTO``, ``COMPATIBLE`` ...), from
    the ``CNR:`` field MKL's verbose mode prints for one small sgemm (captured from file descriptor 1)."""
    import torch

    if not torch.backends.mkl.is_available():
        return None
    a = torch.ones(4, 4)  # no random numbers: reading the mode back consumes nothing of a run's streams
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile() as f:
        try:
            os.dup2(f.fileno(), 1)
            with torch.backends.mkl.verbose(torch.backends.mkl.VERBOSE_ON):
                torch.mm(a, a)
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        f.seek(0)
        text = f.read().decode(errors="replace")
    found = re.search(r"CNR:(\S+)", text)
    return found.group(1) if found else None


def _openblas_core() -> str | None:
    """The core type numpy's OpenBLAS chose (its ``get_corename``), or None where it is not reachable."""
    import ctypes

    import numpy as np

    libs = Path(np.__file__).resolve().parent.parent / "numpy.libs"
    for path in sorted(libs.glob("libscipy_openblas*.so*")):
        lib = ctypes.CDLL(str(path))  # already loaded by numpy: the same handle, no second initialization
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                return fn().decode()
    return None


def _numpy_dispatch() -> list[str]:
    """numpy's runtime SIMD dispatch targets that are enabled here (after ``NPY_DISABLE_CPU_FEATURES``)."""
    try:
        from numpy._core import _multiarray_umath as um
    except ImportError:  # pragma: no cover - numpy < 2
        from numpy.core import _multiarray_umath as um
    return [t for t in um.__cpu_dispatch__ if um.__cpu_features__.get(t)]


@functools.cache
def in_force() -> dict[str, Any]:
    """What this process computes with, read back from the loaded libraries (for run.json).

    ``pinned`` (:func:`pinned_before_load`), ``settings`` (each of :data:`SETTINGS`' variables as this process's
    environment holds it, None when unset), ``torch_cpu_capability``, ``mkl_cnr`` (MKL's reproducibility branch,
    ``OFF`` unpinned), ``openblas_core`` and ``numpy_dispatch`` (enabled SIMD targets), ``cpu_flags``.
    Imports torch and numpy; read once per process (the libraries keep what they chose at load).
    """
    import torch

    return {
        "pinned": pinned_before_load(),
        "settings": {k: os.environ.get(k) for k in SETTINGS},
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "mkl_cnr": _mkl_cnr(),
        "openblas_core": _openblas_core(),
        "numpy_dispatch": _numpy_dispatch(),
        "cpu_flags": cpu_flags(),
    }
