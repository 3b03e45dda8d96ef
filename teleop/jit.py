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
upgrade, or an edit while developing). So the cache lives in a directory ``omniteleop-<fingerprint>``
named after every kernel module's source and numba's code-generation settings
(:func:`kernel_fingerprint`): any change to any of them starts a fresh cache. The base directory is
``NUMBA_CACHE_DIR`` when set (the systemd units set it: an installed package is read-only), else
``teleop/__pycache__/numba`` when writable, else ``~/.cache/omniteleop/numba``.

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
# a kernel module decorates with ``@kernel`` (or ``@<module>.kernel``): the fingerprint finds them by that line
_MARK = re.compile(rb"^[ \t]*@([\w.]+\.)?kernel\b", re.M)
# numba settings that change the machine code without changing any source (NUMBA_BOUNDSCHECK=1 while
# debugging must not leave bounds-checked code behind, nor reuse unchecked code)
_CONFIG_KEYS = ("BOUNDSCHECK", "OPT", "DEBUGINFO_DEFAULT", "CPU_NAME", "CPU_FEATURES", "FULL_TRACEBACKS")


def kernel_fingerprint(root: Path = _ROOT) -> str:
    """SHA-256 (16 hex digits) over numba's version and code-generation settings, and the path and source of
    ``teleop/jit.py`` and of every module of the project's packages under ``root`` that defines a kernel."""
    h = hashlib.sha256(repr((numba.__version__, *(getattr(numba.core.config, k, None) for k in _CONFIG_KEYS)))
                       .encode())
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


CACHE_PREFIX = "omniteleop-"  # caches of earlier sources are recognised by it (teleop precompile prunes them)
CACHE_DIR = _cache_base() / (CACHE_PREFIX + kernel_fingerprint())
numba.core.config.CACHE_DIR = str(CACHE_DIR)  # read when each @kernel below is decorated

kernel = numba.njit(cache=True, error_model="numpy", fastmath=False)
