"""The one way numerical kernels are compiled: ``@kernel`` (numba ``njit``, nopython, cached on disk).

A kernel is the implementation, not a second copy of one: the classes of the stations and the simulator
call their kernels, and the tests exercise the kernels through those classes. With ``NUMBA_DISABLE_JIT=1``
the same functions run as plain Python (slow; for debugging and coverage).

Settings, and why:
- ``cache=True``: compiled machine code is kept on disk, so a fresh install compiles once (``teleop
  precompile``, tens of seconds) and later processes load it in milliseconds.
- ``error_model="numpy"``: a division by zero gives inf/nan like NumPy instead of raising, so a kernel
  never throws into the flight loop; callers check finiteness where it matters.
- ``fastmath=False``: results equal the straightforward IEEE arithmetic (tests compare paths to 1e-11).
- no ``parallel``: the kernels are tiny; threads would only add jitter.

Cache location and invalidation. numba keys a cached kernel on its own source file only: a kernel that
calls a kernel of another module keeps stale machine code when only that other module changes (an
upgrade, or an edit while developing). So the cache lives in a directory named after a fingerprint of
every kernel module's source (:func:`kernel_fingerprint`): any change to any of them starts a fresh
cache. The base directory is ``NUMBA_CACHE_DIR`` when set (the systemd units set it: an installed package
is read-only), else ``teleop/__pycache__/numba`` when writable, else ``~/.cache/omniteleop/numba``.

A class that owns kernels calls each of them once in its constructor (with its own buffers), so a
station compiles or loads everything at start-up (before READY=1) and the first control period never
pays for it.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

import numba
import numba.core.config

_ROOT = Path(__file__).resolve().parents[1]  # the folder holding the project's packages
_PACKAGES = ("teleop", "schemas", "aerial_station", "master_station", "sim_backend")
# a kernel module imports the decorator by name (the fingerprint finds kernel modules by this line)
_MARK = re.compile(rb"^from teleop\.jit import (.*, )?kernel\b", re.M)


def kernel_fingerprint(root: Path = _ROOT) -> str:
    """SHA-256 (16 hex digits) over the path and source of ``teleop/jit.py`` and of every module of the
    project's packages under ``root`` that imports ``kernel`` from it (``from teleop.jit import kernel``)."""
    h = hashlib.sha256()
    files = [root / "teleop" / "jit.py"]
    for pkg in _PACKAGES:
        files += sorted(p for p in (root / pkg).rglob("*.py") if _MARK.search(p.read_bytes()) and p not in files)
    for p in files:
        h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _cache_base() -> Path:
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return Path(env)
    in_tree = Path(__file__).resolve().parent / "__pycache__"
    try:
        in_tree.mkdir(exist_ok=True)
        if os.access(in_tree, os.W_OK):
            return in_tree / "numba"
    except OSError:
        pass
    return Path.home() / ".cache" / "omniteleop" / "numba"


CACHE_DIR = _cache_base() / kernel_fingerprint()
numba.core.config.CACHE_DIR = str(CACHE_DIR)  # read when each @kernel below is decorated

kernel = numba.njit(cache=True, error_model="numpy", fastmath=False)
