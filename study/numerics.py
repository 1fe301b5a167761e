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


# -- the CPU, read from /proc/cpuinfo and sysfs ----------------------------------------------------------------
CPUINFO = Path("/proc/cpuinfo")
"""Where Linux describes the CPU: one block of ``key : value`` lines per logical CPU."""
CPU_CACHE = Path("/sys/devices/system/cpu/cpu0/cache")
"""The first CPU's caches: one ``index<N>/`` folder per cache, with its ``level``, ``type`` and ``size``."""
PIN_FLAGS = ("avx2", "fma", "avx512f")
"""The flags run.json's ``numerics.cpu_flags`` has recorded since training-code version 3 (:func:`in_force`)."""
KERNEL_FLAGS = (
    "avx2",
    "fma",
    "f16c",
    "avx512f",
    "avx512dq",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
)
"""The /proc/cpuinfo flags from which torch, MKL, oneDNN, OpenBLAS and numpy choose their kernels (AVX2, FMA, F16C,
the AVX-512 subsets and AMX), under the names Linux gives them; run.json's ``machine.cpu_flags`` records them."""


def read_cpuinfo() -> str:
    """The text of :data:`CPUINFO`, empty where it cannot be read (not Linux)."""
    try:
        return CPUINFO.read_text(errors="replace")
    except OSError:
        return ""


def cpuinfo_fields(text: str | None = None) -> dict[str, str]:
    """Each field of a /proc/cpuinfo ``text`` (default: this machine's) with its first value: the first CPU's."""
    out: dict[str, str] = {}
    for line in (read_cpuinfo() if text is None else text).splitlines():
        key, sep, value = line.partition(":")
        if sep:
            out.setdefault(key.strip(), value.strip())
    return out


def _cpuinfo(field: str) -> str:
    """The first value of ``field`` in /proc/cpuinfo, empty where there is none."""
    return cpuinfo_fields().get(field, "")


def _number(value: str | None) -> int | None:
    """A decimal /proc/cpuinfo value as an int (None where it is missing or not a number)."""
    try:
        return int(value) if value is not None else None
    except ValueError:
        return None


def cpu_model() -> str:
    """The CPU's ``model name`` from /proc/cpuinfo (``platform.processor()`` where there is none)."""
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def cpu_vendor() -> str:
    """The CPU's ``vendor_id`` from /proc/cpuinfo (``GenuineIntel``, ``AuthenticAMD``), empty where there is none."""
    return _cpuinfo("vendor_id")


def cpu_identity(text: str | None = None) -> dict[str, Any]:
    """The CPU's ``vendor`` (``vendor_id``), ``family`` (``cpu family``), ``model``, ``stepping`` (ints, None where
    missing) and ``model_name`` (``model name``), from a /proc/cpuinfo ``text`` (default: this machine's).

    Family, model and stepping name the microarchitecture where the model name does not (a virtual machine often
    reports only ``AMD EPYC``): AMD family 25 is Zen 3/4, family 26 Zen 5; Intel family 6 with its model number.
    """
    f = cpuinfo_fields(text)
    return {
        "vendor": f.get("vendor_id", ""),
        "family": _number(f.get("cpu family")),
        "model": _number(f.get("model")),
        "stepping": _number(f.get("stepping")),
        "model_name": f.get("model name", ""),
    }


def cpu_caches(root: Path = CPU_CACHE) -> list[dict[str, Any]]:
    """The first CPU's caches from sysfs ``root`` (``index<N>/level``, ``type``, ``size``), in index order: each
    ``{"level": 1, "type": "Data", "size": "48K"}``; empty where sysfs has none."""
    out = []
    folders = [p for p in Path(root).glob("index*") if p.name[5:].isdigit()]
    for folder in sorted(folders, key=lambda p: int(p.name[5:])):
        try:
            level, kind, size = ((folder / n).read_text().strip() for n in ("level", "type", "size"))
        except OSError:
            continue
        out.append({"level": _number(level), "type": kind, "size": size})
    return out


def cpu_flags(names: tuple[str, ...] = PIN_FLAGS, text: str | None = None) -> dict[str, bool]:
    """Whether the CPU reports each flag of ``names`` (default :data:`PIN_FLAGS`: AVX2, FMA and AVX-512F), from the
    first ``flags`` line of a /proc/cpuinfo ``text`` (default: this machine's)."""
    flags = set(cpuinfo_fields(text).get("flags", "").split())
    return {name: name in flags for name in names}


def _cache_name(cache: dict[str, Any]) -> str:
    kind = {"Data": "d", "Instruction": "i"}.get(cache["type"], "")
    return f"L{cache['level']}{kind} {cache['size']}"


def cpu_description(text: str | None = None, cache_root: Path | None = None) -> str:
    """One line that says which CPU this is, for a log: model name, vendor, family, model and stepping, the caches
    and which of :data:`KERNEL_FLAGS` it has (and has not), from a /proc/cpuinfo ``text`` and sysfs ``cache_root``
    (default: this machine's)."""
    ident = cpu_identity(text)
    name = ident["model_name"] or (cpu_model() if text is None else "") or "unknown CPU"
    numbers = ", ".join(f"{k} {ident[k]}" for k in ("family", "model", "stepping") if ident[k] is not None)
    caches = ", ".join(_cache_name(c) for c in cpu_caches(CPU_CACHE if cache_root is None else cache_root))
    flags = cpu_flags(KERNEL_FLAGS, text)
    has = " ".join(k for k, v in flags.items() if v) or "none"
    lacks = " ".join(k for k, v in flags.items() if not v)
    parts = [p for p in (ident["vendor"] or "unknown vendor", numbers) if p]
    without = f"; not {lacks}" if lacks else ""
    return f"{name} ({' '.join(parts)}; caches {caches or 'unknown'}; kernel flags {has}{without})"


# -- what is in force, read back from the loaded libraries ----------------------------------------------------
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
    ``OFF`` unpinned), ``openblas_core`` and ``numpy_dispatch`` (enabled SIMD targets), ``cpu_flags`` (of
    :data:`PIN_FLAGS`; run.json's ``machine`` block has the others).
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
