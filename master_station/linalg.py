"""Small allocation-light linear-algebra helpers (LAPACK wrappers for off-line use; the 1 kHz path
uses the kernels in ``core_kernels``)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from .core_kernels import clamp_wrench as _clamp_wrench_kernel


def spd_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve A x = b for symmetric positive-definite A (LAPACK dposv: ~1 us vs ~12 us for np.linalg.solve)."""
    _, x, info = lapack.dposv(A, b)
    if info != 0:
        return np.linalg.lstsq(A, b, rcond=None)[0]
    return x


def dls_buffer(rows: int, cols: int, damping: float) -> np.ndarray:
    """Stacked matrix [B; lambda I] (rows + cols, cols) for ``dls_solve``, Fortran order; the caller fills
    the top ``rows`` rows with B before each solve."""
    aug = np.zeros((rows + cols, cols), order="F")
    aug[rows:] = damping * np.eye(cols)
    return aug


def dls_solve(aug: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x = argmin ||B x - c||^2 + lambda^2 ||x - x0||^2 for aug = [B; lambda I], rhs = [c; lambda x0], i.e.
    (B^T B + lambda^2 I) x = B^T c + lambda^2 x0, by one QR least-squares solve (LAPACK dgels) of the
    stacked system: the same solution as forming the damped normal equations and solving them with
    Cholesky, in one call. Needs lambda > 0 (full column rank). Returns a view of length cols."""
    _, x, info = lapack.dgels(aug, rhs)
    if info != 0:
        x = np.linalg.lstsq(aug, rhs, rcond=None)[0]
    return x[: aug.shape[1]]


def clamp_norm(x: np.ndarray, limit: float) -> None:
    """Scale x in place so that ||x|| <= limit (direction kept)."""
    n = float(np.sqrt(x @ x))
    if n > limit:
        x *= limit / n


# clamp_wrench(fx, fy, fz, tx, ty, tz, force_max, torque_max) -> six floats: the force and torque norms
# clamped (directions kept). The kernel itself (callable from Python), so there is one implementation.
clamp_wrench = _clamp_wrench_kernel
