"""SO(3) kernels for the master station's 1 kHz path (numba, ``teleop.jit.kernel``).

``exp3`` / ``log3`` are pinocchio's ``pin.exp3`` / ``pin.log3`` (pinocchio 3.x ``spatial/explog.hxx``,
``spatial/log.hxx``: same branches, same Taylor thresholds eps^(1/4) and eps^(1/3), log3 on the
re-orthonormalised matrix), so the kernels reproduce what the Python code got from pinocchio to
rounding. ``log_so3`` is ``teleop.lie.log_so3`` (arccos form, vee near 0, axis from the diagonal near pi).
All take and return rotation matrices as (3, 3) float arrays and rotation vectors as (3,) arrays or
float triples; none allocates except where noted, none raises.
"""

from __future__ import annotations

import math

import numpy as np

from teleop.jit import kernel

EPS = float(np.finfo(float).eps)
PREC2 = math.pow(EPS, 1.0 / 3.0)  # pinocchio TaylorSeriesExpansion<double>::precision<2>()
PREC3 = math.pow(EPS, 1.0 / 4.0)  # ... precision<3>()
PI = math.pi


@kernel
def exp3(vx, vy, vz, R):
    """R = exp([v]_x) (Rodrigues, pin.exp3) written into R (3, 3)."""
    t2 = vx * vx + vy * vy + vz * vz + EPS * EPS
    t = math.sqrt(t2)
    st, ct = math.sin(t), math.cos(t)
    if t > PREC3:
        a_vxvx = (1.0 - ct) / t2
        a_vx = st / t
    else:
        a_vxvx = 0.5 - t2 / 24.0
        a_vx = 1.0 - t2 / 6.0
        ct = 1.0 - t2 / 2.0
    ax, ay, az = a_vxvx * vx, a_vxvx * vy, a_vxvx * vz
    R[0, 0] = ax * vx + ct
    R[0, 1] = ax * vy - a_vx * vz
    R[0, 2] = ax * vz + a_vx * vy
    R[1, 0] = ay * vx + a_vx * vz
    R[1, 1] = ay * vy + ct
    R[1, 2] = ay * vz - a_vx * vx
    R[2, 0] = az * vx - a_vx * vy
    R[2, 1] = az * vy + a_vx * vx
    R[2, 2] = az * vz + ct


@kernel
def _theta_axis(i0, val, Rn):
    """pinocchio internal::compute_theta_axis<i0> (log3 near pi): (angle, axis_x, axis_y, axis_z)."""
    i1 = (i0 + 1) % 3
    i2 = (i0 + 2) % 3
    s = math.sqrt(val + EPS + EPS * EPS) * (1.0 if Rn[i2, i1] >= Rn[i1, i2] else -1.0)
    ax = np.zeros(3)
    ax[i0] = s / 2.0
    ax[i1] = 1.0 / (2.0 * s) * (Rn[i1, i0] + Rn[i0, i1])
    ax[i2] = 1.0 / (2.0 * s) * (Rn[i2, i0] + Rn[i0, i2])
    w = 1.0 / (2.0 * s) * (Rn[i2, i1] - Rn[i1, i2])
    n = math.sqrt(ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2])
    return 2.0 * math.atan2(n, w), ax[0] / n, ax[1] / n, ax[2] / n


@kernel
def log3(R):
    """Rotation vector of R (pin.log3) as a float triple (angle in [0, pi])."""
    # renormalize_rotation_matrix: c0, c1 normalised, c2 = c0 x c1, c0 = c1 x c2
    n0 = math.sqrt(R[0, 0] * R[0, 0] + R[1, 0] * R[1, 0] + R[2, 0] * R[2, 0])
    n1 = math.sqrt(R[0, 1] * R[0, 1] + R[1, 1] * R[1, 1] + R[2, 1] * R[2, 1])
    a0, a1, a2 = R[0, 0] / n0, R[1, 0] / n0, R[2, 0] / n0
    b0, b1, b2 = R[0, 1] / n1, R[1, 1] / n1, R[2, 1] / n1
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    a0, a1, a2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    tr = a0 + b1 + c2
    cos_value = (tr - 1.0) / 2.0
    if cos_value < -1.0 + PREC2:  # singular case theta ~ pi: axis from the largest diagonal entry
        Rn = np.empty((3, 3))
        Rn[0, 0], Rn[1, 0], Rn[2, 0] = a0, a1, a2
        Rn[0, 1], Rn[1, 1], Rn[2, 1] = b0, b1, b2
        Rn[0, 2], Rn[1, 2], Rn[2, 2] = c0, c1, c2
        v0, v1, v2 = 2.0 * a0 - tr + 1.0, 2.0 * b1 - tr + 1.0, 2.0 * c2 - tr + 1.0
        if v0 >= v1:
            i0, val = (0, v0) if v0 >= v2 else (2, v2)
        else:
            i0, val = (1, v1) if v1 >= v2 else (2, v2)
        th, x, y, z = _theta_axis(i0, val, Rn)
        return th * x, th * y, th * z
    acos_expansion = math.sqrt(2.0 * (1.0 - cos_value) + EPS * EPS)
    if tr <= 3.0 - PREC2:
        theta = math.acos(cos_value) if tr >= -1.0 + PREC2 else PI - acos_expansion
    else:
        theta = acos_expansion
    # unSkew of the renormalised matrix
    w0, w1, w2 = 0.5 * (b2 - c1), 0.5 * (c0 - a2), 0.5 * (a1 - b0)
    if theta >= PREC2:
        t = theta / math.sin(theta)
    else:
        n2 = w0 * w0 + w1 * w1 + w2 * w2
        t = 1.0 + n2 / 6.0 + n2 * n2 * 3.0 / 40.0
    return t * w0, t * w1, t * w2


@kernel
def log_so3(R):
    """teleop.lie.log_so3 (rotation vector, angle in [0, pi]) as a float triple."""
    cos_t = min(max(0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0), -1.0), 1.0)
    theta = math.acos(cos_t)
    if theta < 1e-9:  # first-order: R ~ I + hat(w)
        return 0.5 * (R[2, 1] - R[1, 2]), 0.5 * (R[0, 2] - R[2, 0]), 0.5 * (R[1, 0] - R[0, 1])
    if PI - theta < 1e-6:  # near pi: axis from the largest diagonal element of (R + I) / 2
        k = 0
        for i in range(1, 3):
            if R[i, i] > R[k, k]:
                k = i
        m0 = 0.5 * (R[0, k] + (1.0 if k == 0 else 0.0))
        m1 = 0.5 * (R[1, k] + (1.0 if k == 1 else 0.0))
        m2 = 0.5 * (R[2, k] + (1.0 if k == 2 else 0.0))
        mk = m0 if k == 0 else (m1 if k == 1 else m2)
        s = math.sqrt(max(mk, 1e-12))
        x, y, z = m0 / s, m1 / s, m2 / s
        n = math.sqrt(x * x + y * y + z * z)
        return theta * x / n, theta * y / n, theta * z / n
    c = theta / (2.0 * math.sin(theta))
    return c * (R[2, 1] - R[1, 2]), c * (R[0, 2] - R[2, 0]), c * (R[1, 0] - R[0, 1])


@kernel
def matmul3(A, B, out):
    """out = A B for (3, 3) arrays (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@kernel
def matmul3_tn(A, B, out):
    """out = A^T B for (3, 3) arrays (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]


@kernel
def matmul3_nt(A, B, out):
    """out = A B^T for (3, 3) arrays (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[j, 0] + A[i, 1] * B[j, 1] + A[i, 2] * B[j, 2]
