"""The twin's compiled C kernel: the FMU's C model (``twin/fmu/src``) built once into a
shared library and called through ctypes, a block of steps a call.

:func:`c_kernel` compiles ``twin/fmu/src/twin_block.c`` (which includes the FMU's
``valve_model.c``) with the FMU's compiler flags on first use and keeps the library in a
cache (``$VALVEBENCH_KERNEL_CACHE``, else ``$XDG_CACHE_HOME/valvebench``, else
``~/.cache/valvebench``), named by a hash of the sources, the flags and the compiler,
so a change to any of them builds a new one, and later processes load it at once — as
numba keeps its kernels. No compiler, a failing build or a cache that cannot be written:
None (logged once), and the twin runs its numba kernel. ``$VALVEBENCH_KERNEL`` chooses:
``auto`` (default: C if it builds), ``c`` (C or an error), ``numba``.

ctypes releases the GIL for the call, so other threads (a server's RPC threads) run while
a block steps, and the block's Python overhead is one call, not one per step.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import subprocess
import tempfile
import threading
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

SRC = Path(__file__).parent / "fmu" / "src"
SOURCES = ("twin_block.c", "valve_model.c", "valve_model.h")
#: the FMU binary's flags (twin/fmu/export.py CFLAGS: C99, no contraction of a*b+c into
#: one rounding, as numba does not contract either) and the layout version the library
#: must report
VERSION = 2
BACKENDS = ("auto", "c", "numba")
#: slots of the packed parameters (twin/model.py layout) that twin_block.c does not map:
#: unused today; a parameter added there must be mapped in twin_block.c (and taken off
#: this list), and until then a non-zero value in one is refused, not silently ignored
UNMAPPED_P = (30, 31)

_lock = threading.Lock()
_loaded: CKernel | None = None
_tried = False


class KernelError(RuntimeError):
    """The C kernel was asked for ($VALVEBENCH_KERNEL=c) and cannot be built or loaded."""


class CKernel:
    """The loaded library: :meth:`run` is :func:`twin.model.run` on the same arrays."""

    def __init__(self, path: Path) -> None:
        self.path = path
        lib = ctypes.CDLL(str(path))
        if lib.vb_version() != VERSION:
            raise OSError(f"{path}: layout version {lib.vb_version()}, expected {VERSION}")
        f = lib.vb_run
        vp = ctypes.c_void_p
        f.argtypes = [vp, vp, vp, vp, vp, ctypes.c_double, ctypes.c_long, ctypes.c_long, vp]
        f.argtypes += [vp, ctypes.c_long]
        f.restype = ctypes.c_long
        self._run = f

    def block(self) -> CBlock:
        """A block runner with buffers of its own (one per twin: not shared by threads)."""
        return CBlock(self)


class CBlock:
    """One twin's calls into the C kernel: the inputs copied into buffers kept from call
    to call, whose addresses are taken once (numpy's ``.ctypes`` costs microseconds an
    array; a block at 20 kHz is 20 steps, which the C kernel runs in about one)."""

    def __init__(self, kernel: CKernel) -> None:
        self._run = kernel._run
        self._cap = 0
        self._inp = np.empty((4, 0))
        self._out = np.empty((0, 9))
        self._ptr: list[int] = []
        self._p_arr: np.ndarray | None = None
        self._p_ptr = 0
        self._s_arr: np.ndarray | None = None
        self._s_ptr = 0

    def _grow(self, n: int) -> None:
        cap = max(n, 2 * self._cap, 1024)
        self._inp = np.empty((4, cap))
        self._out = np.empty((cap, 9))
        base = self._inp.ctypes.data
        self._ptr = [base + i * cap * 8 for i in range(4)] + [self._out.ctypes.data]
        self._cap = cap

    def run(
        self,
        P: np.ndarray,
        S: np.ndarray,
        u: np.ndarray,
        ps: float | np.ndarray,
        pt: float | np.ndarray,
        dt: float,
        decim: int,
        load: np.ndarray | None,
    ) -> np.ndarray:
        """As :func:`twin.model.run` on ``P`` and ``S`` (float64, contiguous, edited in
        place): ``len(u)`` steps of ``dt``; ``ps``, ``pt`` [Pa] a value or one a step,
        ``load`` None or one opening a step (0 … 1); returns the ``len(u)//decim`` rows."""
        n = u.shape[0]
        if n > self._cap:
            self._grow(n)
        inp = self._inp
        inp[0, :n] = u
        inp[1, :n] = ps
        inp[2, :n] = pt
        nload = 0
        if load is not None:
            inp[3, :n] = load
            nload = n
        if P is not self._p_arr:
            if P.dtype != np.float64 or not P.flags.c_contiguous or P.shape[0] < 64:
                raise ValueError("P: the packed parameters, 64 contiguous float64")
            self._p_arr, self._p_ptr = P, P.ctypes.data
        if S is not self._s_arr:
            if S.dtype != np.float64 or not S.flags.c_contiguous or S.shape[0] < 15:
                raise ValueError("S: the state, 15 contiguous float64")
            self._s_arr, self._s_ptr = S, S.ctypes.data
        for i in UNMAPPED_P:
            if P[i] != 0.0:
                raise ValueError(
                    f"P[{i}] = {P[i]:g}: a parameter the C kernel does not map "
                    "(twin/fmu/src/twin_block.c); run numba's kernel or map it there"
                )
        q = self._ptr
        rows = self._run(
            self._p_ptr, self._s_ptr, q[0], q[1], q[2], dt, n, decim, q[4], q[3], nload
        )
        return self._out[:rows].copy()


def backend_wanted() -> str:
    """``$VALVEBENCH_KERNEL``: auto, c or numba (ValueError naming it otherwise)."""
    want = os.environ.get("VALVEBENCH_KERNEL", "auto").strip().lower() or "auto"
    if want not in BACKENDS:
        raise ValueError(f"$VALVEBENCH_KERNEL is {want!r}: one of {', '.join(BACKENDS)}")
    return want


def cache_dir() -> Path:
    env = os.environ.get("VALVEBENCH_KERNEL_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "valvebench"


def _compiler_id(cc: list[str]) -> str:
    try:
        done = subprocess.run([*cc, "--version"], capture_output=True, text=True, timeout=30)
        return done.stdout.splitlines()[0] if done.stdout else cc[0]
    except (OSError, subprocess.SubprocessError):
        return cc[0]


def library_path(cc: list[str]) -> Path:
    """Where the library for these sources, flags and compiler is cached."""
    from .fmu.export import CFLAGS

    h = hashlib.sha256()
    for name in SOURCES:
        h.update((SRC / name).read_bytes())
    h.update(" ".join((*cc, *CFLAGS, _compiler_id(cc))).encode())
    return cache_dir() / f"twin-kernel-{h.hexdigest()[:16]}.so"


def build(target: Path, cc: list[str]) -> None:
    """Compile the kernel into ``target`` (written whole or not at all)."""
    from .fmu.export import CFLAGS

    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".twin-kernel-", suffix=".so")
    os.close(fd)
    cmd = [*cc, *CFLAGS, f"-I{SRC}", str(SRC / "twin_block.c"), "-o", tmp, "-lm"]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise OSError(f"the C compiler {cc[0]} failed: {done.stderr.strip()}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def c_kernel() -> CKernel | None:
    """The C kernel, built on first use and cached; None when numba is to run (asked
    for, or no compiler, or the build failed: logged once). KernelError if
    ``$VALVEBENCH_KERNEL=c`` and it cannot be had."""
    global _loaded, _tried
    want = backend_wanted()
    if want == "numba":
        return None
    with _lock:
        if _loaded is not None or (_tried and want == "auto"):
            return _loaded
        _tried = True
        from .fmu.export import ExportError, find_compiler

        try:
            cc = find_compiler()
            path = library_path(cc)
            if not path.exists():
                log.info("building the twin's C kernel into %s", path)
                build(path, cc)
            _loaded = CKernel(path)
        except (ExportError, OSError, subprocess.SubprocessError) as e:
            if want == "c":
                raise KernelError(f"the twin's C kernel is not available: {e}") from None
            log.warning("the twin's C kernel is not available (%s); running numba's", e)
            return None
        return _loaded


def built() -> bool:
    """Whether the C kernel for the compiler found is in the cache already (False
    without a compiler, or with $VALVEBENCH_KERNEL=numba)."""
    from .fmu.export import ExportError, find_compiler

    if backend_wanted() == "numba":
        return False
    try:
        return library_path(find_compiler()).exists()
    except (ExportError, OSError):
        return False


def backend() -> str:
    """The kernel the twin steps with: "c" or "numba"."""
    return "c" if c_kernel() is not None else "numba"
