"""Numerical kernels of the master core (paper Section III): the one implementation of each equation.

The classes (``MomentumObserver``, ``FeedbackIntake``, ``Admittance``, ``DlsIK``, ``JointPD``,
``CommandMap``) own their buffers and call these kernels; ``MasterCore.step`` calls the two fused
kernels ``core_front`` / ``core_back``, which call the same per-stage kernels (so one step costs two
dispatches besides pinocchio). pinocchio stays in Python: the kernels take its M, C, g, J and the
handle pose as arrays.

Buffer layouts (float64, C-contiguous, 1-D unless noted; the classes expose named views of them, so
write those in place, never rebind them):
  observer  par [a(n), 1-a(n), b(n), f_c(n), eps, lambda^2, force_max, torque_max]
            st  [r(n), w_ext(6), p_prev(n)]           wk [A(36), L(36), Jr(6), x(6), p(n), C^T dq(n)]
  feedback  par [force_max, torque_max, R_OW(9), R_OW == I]     st [w_world(6), w_O(6)]
  admittance (2-D, rows of 3) par [1/M_t, C_t, P_t, 1/M_r, C_r, P_r, p_0, R_0 (3 rows),
                  (max_offset, cos(max_angle), max_angle)]
            st  [p_d, dp_d, R_d (3 rows), Om_d, e_R, X = R_0^T R_d (3 rows)]    wk [E (3 rows), Y (3 rows)]
  IK        par [q_comfort(n), lo(n), hi(n), lo_band(n), hi_band(n), lambda, k, max_step,
                 lambda k_post, lambda k_lim, k_post, k_lim]
            st  [q(n), err(6)]      wk [aug, aug_qr ((6+n) n each), rhs, rhs_qr (6+n each), diag(n), X(9),
                                     A(36), L(36), y(6), x(6), dq(n)]
  joint PD  par [K_p(n), K_d(n), b(n), f_c(n), tau_max(n), eps, ext_comp]
  command   par [K_M(6), l(6), R_WO(9), R_W0(9)]      st [xi_O(6), xi_c(6)]
  core      st  [q_des_prev(n), dq_des(n), e_ee(6)]
  passivity par [dt, v_min^2, alpha_max_t, alpha_max_r, enabled]   st [E(2), alpha(2), dissipated(2)]
Kernels never raise and never allocate on the regular path (error_model="numpy": x/0 -> inf; the
callers validate shapes and check finiteness where it matters).
"""

from __future__ import annotations

import math

import numpy as np

from teleop.jit import kernel

from .so3_kernels import EPS, exp3, log3, matmul3, matmul3_nt, matmul3_tn

HOMING_CODE, ENGAGED_CODE, IDLE_CODE = 0, 1, 2


# ---- small dense linear algebra ---------------------------------------------------------------
@kernel
def _lstsq_fallback(A, b, x):
    """x = the min-norm least-squares solution of A x = b, A (m, n) with m >= n, as numpy's lstsq with
    rcond = eps max(m, n) (singular values s <= rcond s_max dropped), by a one-sided Jacobi SVD; NaN if A or
    b is not finite. Only for degenerate systems (the regular paths are Cholesky / QR); allocates."""
    m, n = A.shape
    for i in range(m):
        if not math.isfinite(b[i]):
            x[:] = np.nan
            return
        for j in range(n):
            if not math.isfinite(A[i, j]):
                x[:] = np.nan
                return
    U, V = A.copy(), np.eye(n)
    for _ in range(80):  # Hestenes sweeps: rotate column pairs of U = A V until they are orthogonal
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                alpha, beta, gamma = 0.0, 0.0, 0.0
                for k in range(m):
                    alpha += U[k, p] * U[k, p]
                    beta += U[k, q] * U[k, q]
                    gamma += U[k, p] * U[k, q]
                if gamma == 0.0 or abs(gamma) <= EPS * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                cs = 1.0 / math.sqrt(1.0 + t * t)
                sn = cs * t
                for k in range(m):
                    up, uq = U[k, p], U[k, q]
                    U[k, p], U[k, q] = cs * up - sn * uq, sn * up + cs * uq
                for k in range(n):
                    vp, vq = V[k, p], V[k, q]
                    V[k, p], V[k, q] = cs * vp - sn * vq, sn * vp + cs * vq
        if not rotated:
            break
    sv = np.zeros(n)  # singular values = column norms of U
    s_max = 0.0
    for i in range(n):
        t = 0.0
        for k in range(m):
            t += U[k, i] * U[k, i]
        sv[i] = math.sqrt(t)
        s_max = max(s_max, sv[i])
    cut = EPS * max(m, n) * s_max
    x[:] = 0.0
    for i in range(n):
        if sv[i] > cut:
            t = 0.0
            for k in range(m):
                t += U[k, i] * b[k]
            t /= sv[i] * sv[i]
            for k in range(n):
                x[k] += t * V[k, i]


@kernel
def spd_solve(A, b, L, x):
    """Solve A x = b for symmetric positive-definite A (n, n) by Cholesky (A = L L^T, L (n, n) workspace);
    falls back to the min-norm least-squares solution when A is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:  # not positive definite (or NaN)
            _lstsq_fallback(A, b, x)
            return
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    for i in range(n):  # L y = b
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@kernel
def lstsq_qr(A, b, diag, x):
    """x = argmin ||A x - b|| for A (m, n), m >= n, full column rank, by Householder QR (as LAPACK dgels).
    A and b are overwritten (reflectors, Q^T b); diag (n) holds R's diagonal. Rank-deficient or
    non-finite A: the min-norm least-squares solution of the original system instead."""
    m, n = A.shape
    for k in range(n):
        s = 0.0
        for i in range(k, m):
            s += A[i, k] * A[i, k]
        nrm = math.sqrt(s)
        if not nrm > 0.0:
            break
        akk = A[k, k]
        alpha = -nrm if akk > 0.0 else nrm
        A[k, k] = akk - alpha  # v = x - alpha e_1, stored in column k
        vnorm2 = s - akk * akk + A[k, k] * A[k, k]
        diag[k] = alpha
        for j in range(k + 1, n):
            d = 0.0
            for i in range(k, m):
                d += A[i, k] * A[i, j]
            c = 2.0 * d / vnorm2
            for i in range(k, m):
                A[i, j] -= c * A[i, k]
        d = 0.0
        for i in range(k, m):
            d += A[i, k] * b[i]
        c = 2.0 * d / vnorm2
        for i in range(k, m):
            b[i] -= c * A[i, k]
    else:
        for i in range(n - 1, -1, -1):  # R x = (Q^T b)[:n]
            s = b[i]
            for j in range(i + 1, n):
                s -= A[i, j] * x[j]
            x[i] = s / diag[i]
        return True
    return False


@kernel
def clamp_wrench(fx, fy, fz, tx, ty, tz, force_max, torque_max):
    """Clamp the force and torque norms of a wrench (directions kept); returns the six floats."""
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    if n > force_max:
        c = force_max / n
        fx, fy, fz = fx * c, fy * c, fz * c
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    if n > torque_max:
        c = torque_max / n
        tx, ty, tz = tx * c, ty * c, tz * c
    return fx, fy, fz, tx, ty, tz


# ---- eq. 8: momentum observer -------------------------------------------------------------------
@kernel
def observer_update(M, C, g, J, dq, tau, dt, started, par, st, wk):
    """One sample of the discretised eq. 8 (see observer.py): p = M dq,
    y = (p - p_prev) / dt - tau - C^T dq + g - tau_f,  r = a r + (1 - a) y,
    w_ext_hat = clamp((J J^T + lambda^2 I)^-1 J r)   (the damped (J^T)^#, in O).
    The first sample (``started`` False) only stores p. Returns True (started)."""
    n = dq.shape[0]
    r, w_ext, p_prev = st[0:n], st[n:n + 6], st[n + 6:2 * n + 6]
    a, oma, b, fc = par[0:n], par[n:2 * n], par[2 * n:3 * n], par[3 * n:4 * n]
    eps, lam2, force_max, torque_max = par[4 * n], par[4 * n + 1], par[4 * n + 2], par[4 * n + 3]
    A, L = wk[0:36].reshape((6, 6)), wk[36:72].reshape((6, 6))
    Jr, x, p, ct = wk[72:78], wk[78:84], wk[84:84 + n], wk[84 + n:84 + 2 * n]
    for i in range(n):  # p = M(q) dq
        s = 0.0
        for j in range(n):
            s += M[i, j] * dq[j]
        p[i] = s
    if not started:
        p_prev[:] = p
        return True
    for i in range(n):  # C^T dq
        s = 0.0
        for j in range(n):
            s += dq[j] * C[j, i]
        ct[i] = s
    for i in range(n):
        di = dq[i]
        y = (p[i] - p_prev[i]) / dt - tau[i] - ct[i] + g[i] + b[i] * di + fc[i] * math.tanh(di / eps)
        r[i] = r[i] * a[i] + y * oma[i]
    p_prev[:] = p
    for i in range(6):  # A = J J^T + lambda^2 I, Jr = J r
        for j in range(6):
            s = 0.0
            for k in range(n):
                s += J[i, k] * J[j, k]
            A[i, j] = s + lam2 if i == j else s
        s = 0.0
        for k in range(n):
            s += J[i, k] * r[k]
        Jr[i] = s
    spd_solve(A, Jr, L, x)
    w_ext[0], w_ext[1], w_ext[2], w_ext[3], w_ext[4], w_ext[5] = clamp_wrench(
        x[0], x[1], x[2], x[3], x[4], x[5], force_max, torque_max)
    return True


# ---- feedback intake (DESIGN 6): accept, scale, clamp, W -> O --------------------------------------
@kernel
def feedback_accept(w, st):
    """Store the sample w (6,) as w_world (st[0:6]) if its sum is finite (iff every element is, unless huge
    finite values overflow: those are rejected too); returns whether it was accepted."""
    s = 0.0
    for i in range(6):
        s += w[i]
    if not math.isfinite(s):
        return False
    for i in range(6):
        st[i] = w[i]
    return True


@kernel
def feedback_wrench(k, par, st):
    """w_O = blockdiag(R_OW, R_OW) clamp(k w_world) into st[6:12] (zero when k == 0)."""
    w, w_O = st[0:6], st[6:12]
    if k == 0.0:
        w_O[:] = 0.0
        return
    fx, fy, fz, tx, ty, tz = clamp_wrench(w[0] * k, w[1] * k, w[2] * k, w[3] * k, w[4] * k, w[5] * k,
                                          par[0], par[1])
    if par[11] != 0.0:  # R_OW = I
        w_O[0], w_O[1], w_O[2], w_O[3], w_O[4], w_O[5] = fx, fy, fz, tx, ty, tz
        return
    R = par[2:11].reshape((3, 3))
    for i in range(3):
        w_O[i] = R[i, 0] * fx + R[i, 1] * fy + R[i, 2] * fz
        w_O[3 + i] = R[i, 0] * tx + R[i, 1] * ty + R[i, 2] * tz


# ---- eq. 9: admittance ---------------------------------------------------------------------------
# (2-D buffers of 3-rows: a 3-vector is a row, a 3x3 matrix three rows; row slices are cheap views)
@kernel
def admittance_error(par, st):
    """e_R = 1/2 (R_0^T R_d - R_d^T R_0)^vee (eq. 9); leaves X = R_0^T R_d in st and returns its trace."""
    R0, R_d, e_R, X = par[7:10], st[2:5], st[6], st[7:10]
    matmul3_tn(R0, R_d, X)
    e_R[0] = 0.5 * (X[2, 1] - X[1, 2])
    e_R[1] = 0.5 * (X[0, 2] - X[2, 0])
    e_R[2] = 0.5 * (X[1, 0] - X[0, 1])
    return X[0, 0] + X[1, 1] + X[2, 2]


@kernel
def admittance_step(w, w2, add_w2, dt, par, st, wk):
    """Advance eq. 9 by dt (semi-implicit Euler) under the wrench [f; tau] (in O) w, or w + w2 if ``add_w2``:
        dp_d += dt M_t^-1 (f - C_t dp_d - P_t (p_d - p_0)),  p_d += dt dp_d        (O)
        Om_d += dt M_r^-1 (R_d^T tau - C_r Om_d - P_r e_R),   R_d <- R_d exp(dt Om_d)  (desired handle frame)
    then the workspace bounds ||p_d - p_0|| <= max_offset, angle(R_0^T R_d) <= max_angle (the velocity
    component along a clamped direction is removed)."""
    inv_m_t, c_t, k_t, inv_m_r, c_r, k_r = par[0], par[1], par[2], par[3], par[4], par[5]
    p0, R0 = par[6], par[7:10]
    max_offset, cos_max, max_angle = par[10, 0], par[10, 1], par[10, 2]
    p_d, v_d, R_d, om_d, e_R, X = st[0], st[1], st[2:5], st[5], st[6], st[7:10]
    E = wk[0:3]
    if add_w2:
        fx, fy, fz, tx, ty, tz = w[0] + w2[0], w[1] + w2[1], w[2] + w2[2], w[3] + w2[3], w[4] + w2[4], w[5] + w2[5]
    else:
        fx, fy, fz, tx, ty, tz = w[0], w[1], w[2], w[3], w[4], w[5]
    # translation
    px, py, pz = p_d[0], p_d[1], p_d[2]
    vx, vy, vz = v_d[0], v_d[1], v_d[2]
    vx += (fx - c_t[0] * vx - k_t[0] * (px - p0[0])) * (dt * inv_m_t[0])
    vy += (fy - c_t[1] * vy - k_t[1] * (py - p0[1])) * (dt * inv_m_t[1])
    vz += (fz - c_t[2] * vz - k_t[2] * (pz - p0[2])) * (dt * inv_m_t[2])
    px += dt * vx
    py += dt * vy
    pz += dt * vz
    dx, dy, dz = px - p0[0], py - p0[1], pz - p0[2]
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    if n > max_offset:  # workspace bound
        ux, uy, uz = dx / n, dy / n, dz / n
        px, py, pz = p0[0] + max_offset * ux, p0[1] + max_offset * uy, p0[2] + max_offset * uz
        vu = max(vx * ux + vy * uy + vz * uz, 0.0)
        vx, vy, vz = vx - vu * ux, vy - vu * uy, vz - vu * uz
    p_d[0], p_d[1], p_d[2] = px, py, pz
    v_d[0], v_d[1], v_d[2] = vx, vy, vz
    # rotation, torque mapped into the desired handle frame: dOm = R_d^T tau - C_r Om - P_r e_R
    ox, oy, oz = om_d[0], om_d[1], om_d[2]
    ex, ey, ez = e_R[0], e_R[1], e_R[2]
    ox += (R_d[0, 0] * tx + R_d[1, 0] * ty + R_d[2, 0] * tz - c_r[0] * ox - k_r[0] * ex) * (dt * inv_m_r[0])
    oy += (R_d[0, 1] * tx + R_d[1, 1] * ty + R_d[2, 1] * tz - c_r[1] * oy - k_r[1] * ey) * (dt * inv_m_r[1])
    oz += (R_d[0, 2] * tx + R_d[1, 2] * ty + R_d[2, 2] * tz - c_r[2] * oz - k_r[2] * ez) * (dt * inv_m_r[2])
    exp3(dt * ox, dt * oy, dt * oz, E)
    matmul3(R_d, E, X)
    R_d[:, :] = X
    tr = admittance_error(par, st)
    if 0.5 * (tr - 1.0) < cos_max:  # angle of R_0^T R_d beyond the bound
        rx, ry, rz = log3(X)
        nr = math.sqrt(rx * rx + ry * ry + rz * rz)
        ux, uy, uz = rx / nr, ry / nr, rz / nr
        exp3(max_angle * ux, max_angle * uy, max_angle * uz, E)
        matmul3(R0, E, R_d)
        ou = max(ox * ux + oy * uy + oz * uz, 0.0)
        ox, oy, oz = ox - ou * ux, oy - ou * uy, oz - ou * uz
        admittance_error(par, st)
    om_d[0], om_d[1], om_d[2] = ox, oy, oz


@kernel
def deviation(par, st, e_ee):
    """e_ee = [p_d - p_0; e_R] (eq. 10) into e_ee (6,)."""
    p_d, p0, e_R = st[0], par[6], st[6]
    for i in range(3):
        e_ee[i] = p_d[i] - p0[i]
        e_ee[3 + i] = e_R[i]


@kernel
def homing_step(dt, homing_speed, homing_rate, par, st, wk):
    """Rate-limit the desired pose back to neutral: p_d moves by <= homing_speed dt towards p_0, R_d
    rotates by <= homing_rate dt towards R_0 (R_d <- R_d exp(log(R_d^T R_0) clipped)); dp_d = Om_d = 0.
    Returns True when both were within one step (neutral reached)."""
    p0, R0 = par[6], par[7:10]
    p_d, v_d, R_d, om_d = st[0], st[1], st[2:5], st[5]
    E, Y = wk[0:3], wk[3:6]
    dx, dy, dz = p0[0] - p_d[0], p0[1] - p_d[1], p0[2] - p_d[2]
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    step = homing_speed * dt
    if n <= step:
        p_d[0] += dx
        p_d[1] += dy
        p_d[2] += dz
    else:
        c = step / n
        p_d[0] += dx * c
        p_d[1] += dy * c
        p_d[2] += dz * c
    matmul3_tn(R_d, R0, Y)
    rx, ry, rz = log3(Y)
    ang = math.sqrt(rx * rx + ry * ry + rz * rz)
    rstep = homing_rate * dt
    if ang > rstep:
        c = rstep / ang
        rx, ry, rz = rx * c, ry * c, rz * c
    exp3(rx, ry, rz, E)
    matmul3(R_d, E, Y)
    R_d[:, :] = Y
    v_d[:] = 0.0
    om_d[:] = 0.0
    return n <= step and ang <= rstep


@kernel
def near_neutral(p_ee, R_ee, par, wk, pos_tol, angle_tol):
    """||p_ee - p_0|| <= pos_tol and angle(R_0^T R_ee) <= angle_tol (measured handle at neutral)."""
    p0, R0, Y = par[6], par[7:10], wk[3:6]
    matmul3_tn(R0, R_ee, Y)
    rx, ry, rz = log3(Y)
    ang = math.sqrt(rx * rx + ry * ry + rz * rz)
    dx, dy, dz = p_ee[0] - p0[0], p_ee[1] - p0[1], p_ee[2] - p0[2]
    return math.sqrt(dx * dx + dy * dy + dz * dz) <= pos_tol and ang <= angle_tol


# ---- DLS IK with null-space projection (Section III-C) -------------------------------------------
@kernel
def pose_error(p_ee, R_ee, p_des, R_des, err, X):
    """e = [p_des - p(q); R(q) log(R(q)^T R_des)] (world-aligned, O) into err (6,); X: (3, 3) workspace."""
    for i in range(3):
        err[i] = p_des[i] - p_ee[i]
    matmul3_tn(R_ee, R_des, X)
    rx, ry, rz = log3(X)
    for i in range(3):
        err[3 + i] = R_ee[i, 0] * rx + R_ee[i, 1] * ry + R_ee[i, 2] * rz


@kernel
def _ik_apply(q, dq, lo, hi, max_step):
    """q <- clip(q + dq, lo, hi) with ||dq||_inf <= max_step (dq scaled in place)."""
    n = q.shape[0]
    peak = -np.inf
    for i in range(n):
        peak = max(peak, abs(dq[i]))
    if peak > max_step:
        c = max_step / peak
        for i in range(n):
            dq[i] *= c
    for i in range(n):
        x = q[i] + dq[i]
        q[i] = max(min(x, hi[i]), lo[i])


@kernel
def ik_iterate(J, p_ee, R_ee, p_des, R_des, band_ok, par, st, wk):
    """One DLS + null-space iteration from q (J, p_ee, R_ee evaluated at q by pinocchio):
        dq = J# (k e) + (I - J# J) z,  J# = J^T (J J^T + lambda^2 I)^-1,
        z  = k_post (q_comfort - q) + k_lim barrier(q),  barrier = max(lo_band - q, 0) - max(q - hi_band, 0),
    solved as the least-squares problem [J; lambda I] dq = [k e; lambda z] (one QR; lambda > 0), with
    e = [p_des - p; log(R_des R^T)] (= R log(R^T R_des)). lambda = 0: dq = J^T x + z with
    (J J^T) x = k e - J z (the min-norm step). Then q <- clip(q + dq, lo, hi), ||dq||_inf <= max_step.
    ``band_ok``: lo_band <= hi_band for every joint, so that barrier = clip(q, lo_band, hi_band) - q."""
    n = J.shape[1]
    m = 6 + n
    q, err = st[0:n], st[n:n + 6]
    q_comfort, lo, hi = par[0:n], par[n:2 * n], par[2 * n:3 * n]
    lo_band, hi_band = par[3 * n:4 * n], par[4 * n:5 * n]
    lam, gain, max_step = par[5 * n], par[5 * n + 1], par[5 * n + 2]
    lam_k_post, lam_k_lim, k_post, k_lim = par[5 * n + 3], par[5 * n + 4], par[5 * n + 5], par[5 * n + 6]
    o = m * n
    aug, aug_qr = wk[0:o].reshape((m, n)), wk[o:2 * o].reshape((m, n))
    o *= 2
    rhs, rhs_qr, diag = wk[o:o + m], wk[o + m:o + 2 * m], wk[o + 2 * m:o + 2 * m + n]
    o += 2 * m + n
    X = wk[o:o + 9].reshape((3, 3))
    A, L = wk[o + 9:o + 45].reshape((6, 6)), wk[o + 45:o + 81].reshape((6, 6))
    y, x, dq = wk[o + 81:o + 87], wk[o + 87:o + 93], wk[o + 93:o + 93 + n]
    if lam > 0.0:
        # the joint-limit barrier is exactly zero unless a joint is inside a margin band
        inside = True
        for i in range(n):
            if q[i] < lo_band[i] or q[i] > hi_band[i]:
                inside = False
        # rhs = [k e; lambda z], z written scaled by lambda
        for i in range(n):
            lz = (q_comfort[i] - q[i]) * lam_k_post
            if not inside:
                if band_ok:
                    t = min(max(q[i], lo_band[i]), hi_band[i]) - q[i]
                else:
                    t = max(lo_band[i] - q[i], 0.0) - max(q[i] - hi_band[i], 0.0)
                lz += t * lam_k_lim
            rhs[6 + i] = lz
        matmul3_nt(R_des, R_ee, X)
        rx, ry, rz = log3(X)
        rhs[0] = gain * (p_des[0] - p_ee[0])
        rhs[1] = gain * (p_des[1] - p_ee[1])
        rhs[2] = gain * (p_des[2] - p_ee[2])
        rhs[3], rhs[4], rhs[5] = gain * rx, gain * ry, gain * rz
        for i in range(m):  # aug = [J; lambda I]
            for j in range(n):
                aug[i, j] = J[i, j] if i < 6 else (lam if i - 6 == j else 0.0)
        aug_qr[:, :] = aug
        rhs_qr[:] = rhs
        if not lstsq_qr(aug_qr, rhs_qr, diag, dq):  # only for non-finite input
            _lstsq_fallback(aug, rhs, dq)
    else:
        pose_error(p_ee, R_ee, p_des, R_des, err, X)
        for i in range(n):
            zi = k_post * (q_comfort[i] - q[i])
            if band_ok:
                zi += k_lim * (min(max(q[i], lo_band[i]), hi_band[i]) - q[i])
            else:
                zi += k_lim * (max(lo_band[i] - q[i], 0.0) - max(q[i] - hi_band[i], 0.0))
            dq[i] = zi
        for i in range(6):  # (J J^T) x = k e - J z
            s = 0.0
            for k in range(n):
                s += J[i, k] * dq[k]
            y[i] = gain * err[i] - s
            for j in range(6):
                s = 0.0
                for k in range(n):
                    s += J[i, k] * J[j, k]
                A[i, j] = s
        spd_solve(A, y, L, x)
        for k in range(n):  # dq = J^T x + z
            s = 0.0
            for i in range(6):
                s += x[i] * J[i, k]
            dq[k] = s + dq[k]
    _ik_apply(q, dq, lo, hi, max_step)


def ik_workspace_size(n: int) -> int:
    """Length of the IK kernel's workspace for n joints."""
    m = 6 + n
    return 2 * m * n + 2 * m + n + 93 + n


# ---- joint PD + gravity + friction feed-forward ---------------------------------------------------
@kernel
def joint_pd(q, dq, q_des, dq_des, g, r, use_r, par, tau, saturated):
    """tau = g + tau_f_ff(dq_des) + K_p (q_des - q) + K_d (dq_des - dq) - k_c r, |tau_i| <= tau_max_i
    (``saturated``: |tau_i| > tau_max_i before the clip)."""
    n = q.shape[0]
    kp, kd, b, fc, tau_max = par[0:n], par[n:2 * n], par[2 * n:3 * n], par[3 * n:4 * n], par[4 * n:5 * n]
    eps, k = par[5 * n], par[5 * n + 1]
    sub = use_r and k != 0.0
    for i in range(n):
        qd, dqd = q_des[i], dq_des[i]
        t = (qd - q[i]) * kp[i] + (dqd - dq[i]) * kd[i] + g[i] + b[i] * dqd + fc[i] * math.tanh(dqd / eps)
        if sub:
            t = t - k * r[i]
        saturated[i] = abs(t) > tau_max[i]
        tau[i] = max(min(t, tau_max[i]), -tau_max[i])


# ---- eq. 10: deadband map, operator -> world, mode gate --------------------------------------------
@kernel
def deadband(e, k_m, l, out):
    """xi_i = 0 if |e_i| <= l_i else K_M,i (e_i - l_i sgn(e_i))   (eq. 10, component-wise)."""
    for i in range(e.shape[0]):
        ei = e[i]
        a = abs(ei) - l[i]
        out[i] = k_m[i] * (a if ei > 0.0 else -a) if (a > 0.0 and ei != 0.0) else 0.0


@kernel
def command_map(e, par, mask, st):
    """xi_O = eq. 10 (e = [p_d - p_0; e_R]), then v_world = R_WO xi_O[:3], omega_world = R_WO R_0 xi_O[3:],
    gated: xi_c = mask * [v_world; omega_world]."""
    xi_O, xi_c = st[0:6], st[6:12]
    deadband(e, par[0:6], par[6:12], xi_O)
    R_WO, R_W0 = par[12:21].reshape((3, 3)), par[21:30].reshape((3, 3))
    for i in range(3):
        v = R_WO[i, 0] * xi_O[0] + R_WO[i, 1] * xi_O[1] + R_WO[i, 2] * xi_O[2]
        w = R_W0[i, 0] * xi_O[3] + R_W0[i, 1] * xi_O[4] + R_W0[i, 2] * xi_O[5]
        xi_c[i] = v * mask[i]
        xi_c[3 + i] = w * mask[3 + i]


# ---- the fused master-core step ---------------------------------------------------------------------
@kernel
def core_front(J, dq, tau, dt_obs, obs_started, fb_k, state, M, C, g, obs_par, obs_st, obs_wk, fb_par, fb_st, dt,
               homing_speed, homing_rate, adm_par, adm_st, adm_wk):
    """Observer (eq. 8) -> feedback intake -> admittance (eq. 9) / homing, by engagement state:
    HOMING: homing step (operator wrench ignored); ENGAGED: eq. 9 under w_ext_hat + w_filt;
    IDLE: eq. 9 under w_ext_hat (no haptics). Returns True when homing reached neutral.
    (Per-step arguments first, then the ones that are the same every step.)"""
    n = dq.shape[0]
    observer_update(M, C, g, J, dq, tau, dt_obs, obs_started, obs_par, obs_st, obs_wk)
    feedback_wrench(fb_k, fb_par, fb_st)
    w_ext = obs_st[n:n + 6]
    if state == HOMING_CODE:
        return homing_step(dt, homing_speed, homing_rate, adm_par, adm_st, adm_wk)
    # w_ext_hat + w_filt while engaged, w_ext_hat alone while idle
    admittance_step(w_ext, fb_st[6:12], state == ENGAGED_CODE, dt, adm_par, adm_st, adm_wk)
    return False


@kernel
def core_back(J, q, dq, engaged, band_ok, mask, p_ee, R_ee, ik_par, ik_st, ik_wk, core_st, g, r, use_r, jp_par, tau,
              saturated, adm_par, adm_st, cmd_par, cmd_st, dt):
    """Last IK iteration towards (p_d, R_d) -> q_des, dq_des = (q_des - q_des_prev) / dt -> joint PD ->
    e_ee = [p_d - p_0; e_R] -> eq. 10 (xi_c = 0 unless engaged). (Per-step arguments first.)"""
    n = q.shape[0]
    ik_iterate(J, p_ee, R_ee, adm_st[0], adm_st[2:5], band_ok, ik_par, ik_st, ik_wk)
    q_des, q_prev, dq_des, e_ee = ik_st[0:n], core_st[0:n], core_st[n:2 * n], core_st[2 * n:2 * n + 6]
    for i in range(n):
        dq_des[i] = (q_des[i] - q_prev[i]) / dt
        q_prev[i] = q_des[i]
    joint_pd(q, dq, q_des, dq_des, g, r, use_r, jp_par, tau, saturated)
    deviation(adm_par, adm_st, e_ee)
    if engaged:
        command_map(e_ee, cmd_par, mask, cmd_st)
    else:
        cmd_st[6:12] = 0.0


@kernel
def sum_is_finite(q, dq, tau):
    """sum(q) + sum(dq) + sum(tau) is finite (iff every element is, unless huge values overflow)."""
    s = 0.0
    for x in (q, dq, tau):
        t = 0.0
        for i in range(x.shape[0]):
            t += x[i]
        s += t
    return math.isfinite(s)


# ---- time-domain passivity observer / controller on the feedback port (passivity.py) ----------------
#   par [dt, v_min^2, alpha_max_t, alpha_max_r, enabled]      st [E(2), alpha(2), dissipated(2)]
@kernel
def _port_alpha(E, gain, w, v, k, dt, v_min2, alpha_max):
    """alpha of the 3-D port w[k:k+3], v[k:k+3]: min(-E_pred / (|v|^2 dt), alpha_max) when
    E_pred = E - gain w.v dt < 0 and |v| >= v_min, else 0."""
    vx, vy, vz = v[k], v[k + 1], v[k + 2]
    v2 = vx * vx + vy * vy + vz * vz
    if v2 < v_min2:
        return 0.0
    e_pred = E - gain * (w[k] * vx + w[k + 1] * vy + w[k + 2] * vz) * dt
    return min(-e_pred / (v2 * dt), alpha_max) if e_pred < 0.0 else 0.0


@kernel
def passivity_damp(w, v, gain, par, st, out):
    """PC: out = w - (alpha / gain) v per 3-D port (translation, rotation), alpha from :func:`_port_alpha`
    (into st). Returns True when some alpha != 0 (then out was damped)."""
    energy, alpha = st[0:2], st[2:4]
    for i in range(6):
        out[i] = w[i]
    alpha[0] = 0.0
    alpha[1] = 0.0
    if par[4] == 0.0 or gain <= 0.0:
        return False
    dt, v_min2 = par[0], par[1]
    a0 = _port_alpha(energy[0], gain, w, v, 0, dt, v_min2, par[2])  # translational port
    a1 = _port_alpha(energy[1], gain, w, v, 3, dt, v_min2, par[3])  # rotational port
    if a0 == 0.0 and a1 == 0.0:
        return False
    alpha[0], alpha[1] = a0, a1
    for port, a in ((0, a0), (3, a1)):
        if a != 0.0:
            c = a / gain
            for i in range(port, port + 3):
                out[i] = w[i] - c * v[i]
    return True


@kernel
def passivity_observe(w, v, alpha_nonzero, par, st):
    """PO: E -= (w . v) dt per port (power into the network positive); the damper's share alpha |v|^2 dt
    is booked as dissipated."""
    dt = par[0]
    energy, alpha, dissipated = st[0:2], st[2:4], st[4:6]
    energy[0] = energy[0] - (w[0] * v[0] + w[1] * v[1] + w[2] * v[2]) * dt
    energy[1] = energy[1] - (w[3] * v[3] + w[4] * v[4] + w[5] * v[5]) * dt
    if alpha_nonzero:
        dissipated[0] = dissipated[0] + alpha[0] * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) * dt
        dissipated[1] = dissipated[1] + alpha[1] * (v[3] * v[3] + v[4] * v[4] + v[5] * v[5]) * dt


@kernel
def port_velocity(v_d, R_d, om_d, R_WO, rotate, v_ports):
    """Port twist v = [dp_d; R_d Om_d] in O into v_ports[0:6] and in W (R_WO v, or v when R_WO = I) into
    v_ports[6:12]."""
    vo, vw = v_ports[0:6], v_ports[6:12]
    vo[0], vo[1], vo[2] = v_d[0], v_d[1], v_d[2]
    for i in range(3):
        vo[3 + i] = R_d[i, 0] * om_d[0] + R_d[i, 1] * om_d[1] + R_d[i, 2] * om_d[2]
    if not rotate:
        vw[:] = vo
        return
    for i in range(3):
        vw[i] = R_WO[i, 0] * vo[0] + R_WO[i, 1] * vo[1] + R_WO[i, 2] * vo[2]
        vw[3 + i] = R_WO[i, 0] * vo[3] + R_WO[i, 1] * vo[4] + R_WO[i, 2] * vo[5]


@kernel
def port_damp(v_d, R_d, om_d, R_WO, rotate, v_ports, w, gain, par, st, out):
    """``port_velocity`` then ``passivity_damp`` with the W twist (one dispatch for the station)."""
    port_velocity(v_d, R_d, om_d, R_WO, rotate, v_ports)
    return passivity_damp(w, v_ports[6:12], gain, par, st, out)
