"""SO(3) helpers: hat, vee, exp, log, and the attitude error used throughout (DESIGN.md section 5)."""

from __future__ import annotations

import numpy as np

E3 = np.array([0.0, 0.0, 1.0])
GRAVITY = 9.81


def hat(w: np.ndarray) -> np.ndarray:
    """a_x such that hat(a) @ b = a x b."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def vee(W: np.ndarray) -> np.ndarray:
    """Inverse of hat (uses the antisymmetric part)."""
    return 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation matrix of rotation vector w."""
    theta = float(np.linalg.norm(w))
    K = hat(w)
    if theta < 1e-9:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (np.sin(theta) / theta) * K + ((1.0 - np.cos(theta)) / theta**2) * K @ K


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R (angle in [0, pi])."""
    cos_t = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    if theta < 1e-9:
        return vee(R)  # first-order: R ~ I + hat(w)
    if np.pi - theta < 1e-6:
        # near pi: axis from the largest diagonal element of (R + I) / 2
        M = 0.5 * (R + np.eye(3))
        k = int(np.argmax(np.diag(M)))
        axis = M[:, k] / np.sqrt(max(M[k, k], 1e-12))
        return theta * axis / np.linalg.norm(axis)
    return theta / (2.0 * np.sin(theta)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def attitude_error(R: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """e_R = 1/2 (R_d^T R - R^T R_d)^vee = 1/2 (Psi^T - Psi)^vee with Psi = R^T R_d (eq. 11)."""
    Psi = R.T @ R_d
    return vee(0.5 * (Psi.T - Psi))


def psi_entries(R: np.ndarray, R_d: np.ndarray) -> tuple[float, ...]:
    """Psi = R^T R_d as 9 row-major floats (scalar math: cheaper than numpy for one 3x3 in a 200 Hz loop)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R.ravel().tolist()
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = R_d.ravel().tolist()
    return (r00 * d00 + r10 * d10 + r20 * d20, r00 * d01 + r10 * d11 + r20 * d21, r00 * d02 + r10 * d12 + r20 * d22,
            r01 * d00 + r11 * d10 + r21 * d20, r01 * d01 + r11 * d11 + r21 * d21, r01 * d02 + r11 * d12 + r21 * d22,
            r02 * d00 + r12 * d10 + r22 * d20, r02 * d01 + r12 * d11 + r22 * d21, r02 * d02 + r12 * d12 + r22 * d22)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion [w, x, y, z] (w >= 0) of rotation matrix R."""
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    if q[0] < 0:
        q = -q
    return q / np.linalg.norm(q)


def R_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of quaternion [w, x, y, z] (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
