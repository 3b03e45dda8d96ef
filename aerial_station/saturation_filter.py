"""Saturation filter (eq. 22-28): jerk CBF-QP keeping every rotor's planar thrust ||T_i|| <= T_max.

Nominal acceleration/jerk (eq. 22-23): dxi_nom = (xi_1* - xi_e) / T_c1, jerk_nom = (dxi_nom - dxi_e) / T_c2.
Per rotor h_i = T_max^2 - ||T_i||^2 (eq. 24), dT_i = A_i jerk (eq. 25), and eq. (27):

    2 T_i^T A_i jerk <= alpha_T h_i - gamma_T / h_i.

At or over the limit (h_i <= h_floor) h_i is replaced by h_floor > 0, so the right-hand side stays
finite and negative: the constraint then demands a strict decrease of ||T_i||, never an increase
(the raw gamma/h term would flip sign at h < 0 and blow up at h = 0).

Discrete-time guard (our addition, ``guard_cuts = 0`` gives the paper's filter verbatim): with
T_c1 = T_c2 = Delta T one period of jerk moves T_i by dt A_i jerk, which can be large and orthogonal to
T_i, so the linearised eq. (27) alone misses the second-order term. The guard enforces the discrete CBF
||T_i + dt A_i jerk||^2 <= ||T_i||^2 + alpha_T dt h_i (a disk of radius r_i <= T_max) by cutting planes:
every rotor whose predicted thrust (first with jerk_nom, then with each solution) leaves its disk gets a
tangent halfspace n^T (T_i + dt A_i jerk) <= r_i - guard_tol, and the QP is solved again (at most
``guard_cuts`` extra rounds). The first cuts (at jerk_nom) take n from :func:`seed_direction`: the
direction of the point of the disk that the rotor alone would reach with the least W_s-weighted change
of jerk (a 2 x 2 problem), usually close to where the coupled optimum touches the disk; later cuts take
n along the predicted thrust (Kelley). Any such cut is a valid outer approximation of the tightened disk;
the seeded first cuts roughly halve the rounds (bench trajectory: 2.1 QPs per active step instead of 3.9).
Aiming ``guard_tol`` inside, the outer approximation lands inside the exact disk after a few rounds; a
residual (max rounds reached) is in ``guard_violation``.

Solvers: ``"fast"`` (default) runs the whole solve as one compiled kernel call (:func:`_solve_kernel`,
``teleop.jit.kernel``) on buffers allocated in the constructor: the check whether jerk_nom already satisfies
every row (then it is the exact minimiser and no QP is solved), the eq. (27) rows, the seeded first cuts and
the cutting-plane rounds, and the QPs, solved by :func:`aerial_station.qp_dense.qp_solve` (Goldfarb-Idnani
dual active set for the diagonal W_s; each round continues from the previous round's active set, since the
previous optimum stays dual feasible when cuts are appended). The rows are built per rotor in the
thrust-increment space u_i = dt A_i jerk (eq. 25): a row g^T u_i <= s is normalised with the 2 x 2 Gram block
(dt A_i)(dt A_i)^T and scaled as for the qpsolvers back-ends (jerk scaled to O(1), rows normalised in jerk
space, so absolute tolerances mean the same for paper rows and cuts); ``C_all``/``d_all`` receive the same
rows in jerk space. It adds the same rows and cuts in the same rounds as the generic path. Any qpsolvers name
(``"clarabel"``, ``"daqp"``...) solves the same QP through qpsolvers, with the rounds in Python (the
reference). If the QP is infeasible, the solver fails or an input is not finite, the result is flagged
(``feasible = False``, ``status`` says why) and ``jerk`` is the caller's fallback (default: zero jerk,
i.e. keep the current desired acceleration); it is always finite and nothing raises.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from aerial_station import qp_dense
from aerial_station.interaction_filter import SOLVER_OPTIONS, qp_matrix
from teleop.config import doc
from teleop.jit import kernel

Vec6 = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class SaturationFilterParams:
    alpha_T: float = field(default=20.0, metadata=doc("thrust CBF rate alpha_T [1/s]"))
    gamma_T: float = field(default=1.0, metadata=doc("thrust CBF barrier term gamma_T [N^4/s]"))
    h_floor: float = field(default=0.05, metadata=doc("floor on h_i = T_max^2 - ||T_i||^2 [N^2]"))
    T_margin: float = field(
        default=0.3,
        metadata=doc("safety margin [N] (Sec. V.F): AerialCore passes T_max - T_margin to solve() as the threshold"),
    )
    W_s: Vec6 = field(
        default=(1.0, 1.0, 10.0, 1.0, 1.0, 1.0),
        metadata=doc("diag of W_s (jerk deviation; vertical relief costs 10x: it lasts only while descending)"),
    )
    T_c1: float = field(default=0.005, metadata=doc("nominal-acceleration time constant T_c1 [s]"))
    T_c2: float = field(default=0.005, metadata=doc("nominal-jerk time constant T_c2 [s]"))
    dt: float = field(default=0.005, metadata=doc("control period for the discrete-time guard [s]"))
    guard_cuts: int = field(default=8, metadata=doc("cutting-plane rounds of the discrete guard (0: off)"))
    guard_tol: float = field(default=1e-3, metadata=doc("guard cuts aim this far inside the disk [N]"))
    solver: str = field(default="fast", metadata=doc('"fast" (one compiled kernel) or a qpsolvers solver name'))

    def __post_init__(self) -> None:
        if self.h_floor <= 0 or self.T_c1 <= 0 or self.T_c2 <= 0 or min(self.W_s) <= 0:
            raise ValueError("h_floor, T_c1, T_c2 and W_s must be positive")
        if self.alpha_T < 0 or self.gamma_T < 0 or not (math.isfinite(self.T_margin) and self.T_margin >= 0):
            raise ValueError("alpha_T, gamma_T and T_margin must be >= 0")
        if isinstance(self.guard_cuts, bool) or not isinstance(self.guard_cuts, int) or self.guard_cuts < 0:
            raise ValueError("guard_cuts must be an integer >= 0 (0: the paper's filter without the guard)")


@dataclass
class SaturationResult:
    jerk: np.ndarray  # jerk_2* (6,)
    active: bool = False  # some thrust constraint modified the nominal jerk
    feasible: bool = True  # False: QP infeasible / solver error, jerk = fallback
    status: str = "ok"
    guard_violation: float = 0.0  # max_i ||T_i + dt A_i jerk|| - r_i after the last round [N]
    n_constraints: int = 0  # rows of the last QP (n_r paper rows + guard cuts)


def nominal_jerk(xi_1, xi_e, dxi_e, T_c1: float, T_c2: float, out=None) -> np.ndarray:
    """jerk_nom = ((xi_1* - xi_e) / T_c1 - dxi_e) / T_c2 (eq. 22-23)."""
    out = np.empty(6) if out is None else out
    np.subtract(xi_1, xi_e, out=out)
    out /= T_c1
    out -= dxi_e
    out /= T_c2
    return out


# status codes of _solve_kernel: qp_dense's (OK, INFEASIBLE, ITER_LIMIT, NONFINITE, BAD_SIZE), then these
_NONFINITE_INPUT, _BAD_INPUT = len(qp_dense.STATUS), len(qp_dense.STATUS) + 1
_STATUS = (*qp_dense.STATUS, "non-finite input", "bad input shape or type")
_NV = 6  # jerk variables
_SCALARS = (float, int)  # T_max given as one number
_Q_SHAPE = qp_dense.work_shapes(_NV, 1)[0]


@kernel
def _seed(s00, s01, s11, x0, x1, r, iters):
    """:func:`seed_direction` with S = (s00, s01, s01, s11) (the implementation; see there)."""
    n0 = math.hypot(x0, x1)
    if not r > 0.0:
        return x0 / n0, x1 / n0
    mu, ux, uy, nu = 0.0, x0, x1, n0
    p, q, c, det = 1.0, 1.0, 0.0, 1.0
    for it in range(iters + 1):
        if it:
            p, q, c = 1.0 + mu * s00, 1.0 + mu * s11, mu * s01
            det = p * q - c * c  # >= 1 (S is positive semidefinite, mu >= 0)
            ux, uy = (q * x0 - c * x1) / det, (p * x1 - c * x0) / det
            nu = math.hypot(ux, uy)
        psi = 1.0 / nu - 1.0 / r
        if it == iters or abs(psi) * r < 1e-4:
            break
        if it:
            vx, vy = s00 * ux + s01 * uy, s01 * ux + s11 * uy  # du/dmu = -(I + mu S)^-1 S u
            dx, dy = -(q * vx - c * vy) / det, -(p * vy - c * vx) / det
        else:
            dx, dy = -(s00 * ux + s01 * uy), -(s01 * ux + s11 * uy)
        dpsi = -(ux * dx + uy * dy) / (nu * nu * nu)
        if not dpsi > 0.0:
            break
        mu = max(mu - psi / dpsi, 0.0)
    if not (nu > 0.0 and math.isfinite(nu)):
        return x0 / n0, x1 / n0
    return ux / nu, uy / nu


def seed_direction(S, x0: float, x1: float, r: float, iters: int = 2) -> tuple[float, float]:
    """Unit normal of the first guard cut of a rotor whose nominal prediction u0 = (x0, x1) lies outside its
    disk ||u|| <= r: the direction of the point on the disk that this rotor alone reaches with the least
    W_s-weighted change of jerk. With ``S`` = (s00, s01, s10, s11) = (dt A_i) W_s^-1 (dt A_i)^T that point
    is u(mu) = (I + mu S)^-1 u0 with ||u(mu)|| = r, mu >= 0 (Newton on 1/||u||, nearly linear in mu; the
    direction needs no more than a few iterations). Falls back to u0 / ||u0|| (the plain cutting-plane
    normal) if r <= 0 or the result is not finite."""
    s00, s01, _, s11 = S
    return _seed(float(s00), float(s01), float(s11), float(x0), float(x1), float(r), int(iters))


@kernel
def _layout(n, m_max):
    """Offsets into the fast kernel's float workspace F (views: :class:`SaturationFilter`)."""
    o_w = 8  # F[0:5]: alpha_T, gamma_T, h_floor, dt, guard_tol; F[8:14]: W_s
    o_tm2 = o_w + 6  # per-rotor T_max^2 (T_max given as an array)
    o_jerk = o_tm2 + n  # the result
    o_C = o_jerk + 6  # C_all (m_max, 6): the rows in jerk space
    o_d = o_C + 6 * m_max  # d_all
    o_Cs = o_d + m_max  # the QP's rows, scaled
    o_ds = o_Cs + 6 * m_max
    o_nrm = o_ds + m_max  # qp_solve's row norms
    o_Adt = o_nrm + m_max  # dt A (2 n, 6)
    o_S = o_Adt + 12 * n  # per rotor: Gram block (dt A_i)(dt A_i)^T and seed metric (dt A_i) W_s^-1 (dt A_i)^T
    o_rad = o_S + 6 * n  # guard radii r_i
    o_pred = o_rad + n  # predicted thrust / cut normals (n, 2)
    o_y = o_pred + 2 * n  # scaled QP solution
    o_fs = o_y + 6  # scaled linear term
    o_Q = o_fs + 6  # qp_solve's state
    size = o_Q + _Q_SHAPE[0] * _Q_SHAPE[1]
    return o_w, o_tm2, o_jerk, o_C, o_d, o_Cs, o_ds, o_nrm, o_Adt, o_S, o_rad, o_pred, o_y, o_fs, o_Q, size


@kernel
def _add_row(i, g0, g1, s, m, n, sc, Adt, S, C, d, Cs, ds):
    """Append row m: g^T u_i <= s on rotor i's u_i = dt A_i jerk (eq. 25), i.e. (g^T dt A_i) jerk <= s. The QP
    gets it normalised, rn = ||(dt A_i)^T g|| from the Gram block, with the jerk scaled by sc; ``C``/``d``
    (jerk space) get it if it is a cut, m >= n (rows [:n] are there as the paper's 2 A_i^T T_i <= d_i).
    (No literal arguments at the call sites: numba would compile a variant for each.)"""
    cut = m >= n
    rn2 = g0 * g0 * S[i, 0] + 2.0 * g0 * g1 * S[i, 1] + g1 * g1 * S[i, 2]
    rn = math.sqrt(rn2) if rn2 > 0.0 else 0.0
    if rn < 1e-12:  # a row the jerk cannot change (qp_solve: 0 <= s)
        rn = 1e-12
    f = sc / rn
    for c in range(_NV):
        v = g0 * Adt[2 * i, c] + g1 * Adt[2 * i + 1, c]
        Cs[m, c] = f * v
        if cut:
            C[m, c] = v
    ds[m] = s / rn
    if cut:
        d[m] = s
    return m + 1


@kernel
def _solve_kernel(jn, A, T, tmax, vec_tmax, F, I):  # noqa: E741
    """The fast path of :meth:`SaturationFilter.solve` (same rows, cuts and rounds as the generic path). ``F``
    (float) and ``I`` (int: n_r, m_max, guard_cuts, per-rotor flags, qp_solve's ints) are the filter's
    workspaces; T_max is ``tmax`` or, if ``vec_tmax``, per rotor (F's T_max^2 slots). Returns (code, rows,
    guard_violation, active); code 0: ok (jerk in F), else an index into ``_STATUS``."""
    n, m_max, cuts = I[0], I[1], I[2]
    if A.shape[0] != n or A.shape[1] != 2 or A.shape[2] != _NV or T.shape[0] != n or T.shape[1] != 2 \
            or jn.shape[0] != _NV:
        return _BAD_INPUT, n, 0.0, True
    o_w, o_tm2, o_jerk, o_C, o_d, o_Cs, o_ds, o_nrm, o_Adt, o_S, o_rad, o_pred, o_y, o_fs, o_Q, size = _layout(n, m_max)
    if F.shape[0] < size or I.shape[0] < 3 + n + _NV + 3 + m_max:  # workspaces too small (no bounds checks)
        return _BAD_INPUT, n, 0.0, True
    a_T, g_T, hf, dt, tol = F[0], F[1], F[2], F[3], F[4]
    # the check of jerk_nom indexes F directly (views cost a few ns each, this runs at every period)
    if math.isnan(tmax) or not math.isfinite(jn.sum()):  # (T_max = inf: no limit)
        return _NONFINITE_INPUT, n, 0.0, True
    k = min(a_T * dt, 1.0)
    paper_violated = False
    nout = 0
    for i in range(n):
        tc, ts = T[i, 0], T[i, 1]
        ac, as_, cs = 0.0, 0.0, 0.0
        for c in range(_NV):
            ac += A[i, 0, c] * jn[c]
            as_ += A[i, 1, c] * jn[c]
            ci = 2.0 * (tc * A[i, 0, c] + ts * A[i, 1, c])  # eq. (27): c_i = 2 A_i^T T_i
            F[o_C + _NV * i + c] = ci
            cs += ci
        TT = tc * tc + ts * ts
        tm2 = F[o_tm2 + i] if vec_tmax else tmax * tmax
        if not math.isfinite(ac + as_ + cs + TT) or math.isnan(tm2):  # NaN/inf in A_i, T_i or jerk_nom
            return _NONFINITE_INPUT, n, 0.0, True
        h_raw = tm2 - TT  # eq. (24)
        h = h_raw if h_raw > hf else hf
        di = a_T * h - g_T / h  # eq. (27) right-hand side, h floored
        F[o_d + i] = di
        if 2.0 * (tc * ac + ts * as_) > di:  # eq. (27) row i at jerk_nom
            paper_violated = True
        I[3 + i] = 0
        if cuts:
            ri = TT + k * h_raw  # discrete-guard disk: r_i^2 = ||T_i||^2 + min(alpha_T dt, 1) h_i
            ri = math.sqrt(ri) if ri > 0.0 else 0.0
            nc, ns = ac * dt + tc, as_ * dt + ts  # T_i + dt A_i jerk_nom (eq. 25)
            F[o_rad + i], F[o_pred + 2 * i], F[o_pred + 2 * i + 1] = ri, nc, ns
            if math.sqrt(nc * nc + ns * ns) - ri > 0.0:
                I[3 + i] = 1
                nout += 1
    if not paper_violated and nout == 0:  # jerk_nom satisfies every row: it is the exact minimiser
        for c in range(_NV):
            F[o_jerk + c] = jn[c]
        return 0, n, 0.0, False

    W = F[o_w : o_w + _NV]
    jerk = F[o_jerk : o_jerk + _NV]
    C = F[o_C : o_C + _NV * m_max].reshape((m_max, _NV))
    d = F[o_d : o_d + m_max]
    Cs = F[o_Cs : o_Cs + _NV * m_max].reshape((m_max, _NV))
    ds = F[o_ds : o_ds + m_max]
    nrm = F[o_nrm : o_nrm + m_max]
    Adt = F[o_Adt : o_Adt + 2 * _NV * n].reshape((2 * n, _NV))
    S = F[o_S : o_S + 6 * n].reshape((n, 6))
    rad = F[o_rad : o_rad + n]
    pred = F[o_pred : o_pred + 2 * n].reshape((n, 2))
    y = F[o_y : o_y + _NV]
    fs = F[o_fs : o_fs + _NV]
    Q = F[o_Q : o_Q + _Q_SHAPE[0] * _Q_SHAPE[1]].reshape(_Q_SHAPE)
    out = I[3 : 3 + n]  # 1: rotor's predicted thrust outside its disk
    iq = I[3 + n :]
    sc = 1.0  # jerk scaled to O(1) for the QP
    for c in range(_NV):
        sc = max(sc, abs(jn[c]))
    for c in range(_NV):
        fs[c] = -W[c] * jn[c] / sc  # f = -W_s jerk_nom (eq. 28), scaled
    for i in range(n):
        g00, g01, g11, s00, s01, s11 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for c in range(_NV):
            a0, a1 = dt * A[i, 0, c], dt * A[i, 1, c]  # u_i = dt A_i jerk (eq. 25)
            Adt[2 * i, c], Adt[2 * i + 1, c] = a0, a1
            g00 += a0 * a0
            g01 += a0 * a1
            g11 += a1 * a1
            iw = 1.0 / W[c]
            s00 += a0 * a0 * iw
            s01 += a0 * a1 * iw
            s11 += a1 * a1 * iw
        S[i, 0], S[i, 1], S[i, 2], S[i, 3], S[i, 4], S[i, 5] = g00, g01, g11, s00, s01, s11
    for i in range(n):  # eq. (27) in u_i: T_i^T u_i <= d_i dt / 2 (row i)
        _add_row(i, T[i, 0], T[i, 1], d[i] * dt * 0.5, i, n, sc, Adt, S, C, d, Cs, ds)
    m = n
    if nout and m + nout <= m_max:  # first cuts, normals from seed_direction
        for i in range(n):
            if out[i]:
                uc, us = _seed(S[i, 3], S[i, 4], S[i, 5], pred[i, 0], pred[i, 1], rad[i], 2)
                rv = rad[i] - tol
                s = (rv if rv > 0.0 else 0.0) - (uc * T[i, 0] + us * T[i, 1])  # n^T (T_i + u_i) <= r_i - tol
                m = _add_row(i, uc, us, s, m, n, sc, Adt, S, C, d, Cs, ds)

    for c in range(_NV):
        jerk[c] = jn[c]
    gv = 0.0
    for rnd in range(cuts + 1):
        if rnd > 0 or m > n or paper_violated:
            code = qp_dense.qp_solve(W, fs, Cs, ds, m, 1 if rnd > 0 else 0, y, Q, nrm, iq)  # eq. (28)
            if code != 0:
                return code, m, gv, True
            for c in range(_NV):
                jerk[c] = sc * y[c]
        if cuts == 0:
            break
        worst = 0.0
        nout = 0
        for i in range(n):  # predicted thrust T_i + dt A_i jerk against the guard disk
            nc, ns = T[i, 0], T[i, 1]
            for c in range(_NV):
                nc += Adt[2 * i, c] * jerk[c]
                ns += Adt[2 * i + 1, c] * jerk[c]
            nn = math.hypot(nc, ns)
            if not math.isfinite(nn):
                return qp_dense.NONFINITE, m, gv, True
            e = nn - rad[i]
            out[i] = 0
            if e > 0.0:
                out[i] = 1
                nout += 1
                pred[i, 0], pred[i, 1] = nc / nn, ns / nn
                worst = max(worst, e)
        gv = worst
        if rnd == cuts or worst <= 0.0:
            break
        if m + nout <= m_max:  # Kelley cuts along the predicted thrust
            for i in range(n):
                if out[i]:
                    uc, us = pred[i, 0], pred[i, 1]
                    rv = rad[i] - tol
                    s = (rv if rv > 0.0 else 0.0) - (uc * T[i, 0] + us * T[i, 1])
                    m = _add_row(i, uc, us, s, m, n, sc, Adt, S, C, d, Cs, ds)
    active = False
    for c in range(_NV):
        if abs(jerk[c] - jn[c]) > 1e-9 * (1.0 + abs(jn[c])):
            active = True
    return 0, m, gv, active


def _py(fn):
    """The Python function behind a kernel (itself under NUMBA_DISABLE_JIT=1)."""
    return getattr(fn, "py_func", fn)


def _writable_f64(x) -> np.ndarray:
    """A C-contiguous, writable float64 copy (read-only arrays have a type of their own in numba)."""
    return np.array(x, dtype=np.float64, order="C")


class SaturationFilter:
    def __init__(self, params: SaturationFilterParams | None = None, n_rotors: int = 6):
        self.params = p = params or SaturationFilterParams()
        self.n = n_rotors
        self._m_max = m_max = n_rotors * (2 + p.guard_cuts)  # paper rows + cuts before the first and after each solve
        self.Ws = np.array(p.W_s, dtype=float)
        self.H = np.diag(self.Ws)
        self._fast = p.solver == "fast"
        if self._fast:
            # one float and one int workspace for _solve_kernel, sized for m_max rows (numba does not
            # bounds-check); jerk, C_all, d_all are views into F
            lay = _py(_layout)(n_rotors, m_max)
            o_w, o_tm2, o_jerk, o_C, o_d, size = lay[0], lay[1], lay[2], lay[3], lay[4], lay[-1]
            self._F = F = np.zeros(size)
            F[:5] = p.alpha_T, p.gamma_T, p.h_floor, p.dt, p.guard_tol
            F[o_w : o_w + _NV] = self.Ws
            self._tm2 = F[o_tm2 : o_tm2 + n_rotors]
            self.jerk = F[o_jerk : o_jerk + _NV]
            self._C_all = F[o_C : o_C + _NV * m_max].reshape(m_max, _NV)
            self._d_all = F[o_d : o_d + m_max]
            self._I = np.zeros(3 + n_rotors + qp_dense.work_shapes(_NV, m_max)[2], dtype=np.int64)
            self._I[:3] = n_rotors, m_max, p.guard_cuts
            self._kernel = _solve_kernel
            self._warm_up()
        else:
            import qpsolvers

            if p.solver not in qpsolvers.available_solvers:
                raise ValueError(f"QP solver {p.solver!r} not available: {qpsolvers.available_solvers}")
            self._C_all = np.zeros((m_max, 6))  # rows 0..n-1: c_i = 2 A_i^T T_i (eq. 27); then guard cuts
            self._d_all = np.zeros(m_max)
            self.jerk = np.zeros(6)
        seed_direction((1.0, 0.0, 0.0, 1.0), 2.0, 0.0, 1.0)  # compile or load the kernel now (generic path)
        self.C = self._C_all[:n_rotors]
        self._C3 = self.C.reshape(n_rotors, 1, 6)  # view: T_i^T A_i lands in C
        self._TT2 = np.zeros((n_rotors, 2))
        self._r_valid = False
        self.d = self._d_all[:n_rotors]
        self.h = np.zeros(n_rotors)
        self.r = np.zeros(n_rotors)  # discrete-guard radii
        self.f = np.zeros(6)
        self._Tn = np.zeros((n_rotors, 2))
        self._AdtW = np.zeros((n_rotors, 2, 6))
        self._S = np.zeros((n_rotors, 2, 2))
        self._Adt = np.zeros((2 * n_rotors, 6))  # dt A (rows 2i, 2i+1: rotor i)
        self._iWs_arr = 1.0 / self.Ws
        self.result = SaturationResult(self.jerk)

    def _warm_up(self) -> None:
        """Compile (or load from the cache) the fast kernel with the argument types of AerialCore's call (A, T
        strided views of one buffer, jerk_nom a contiguous float64 array), then freeze it: ``disable_compile``
        makes numba convert C-contiguous A, T to these (any-layout) types instead of compiling a second
        specialisation, so no later call compiles and dispatch stays single-signature (faster); other inputs
        are converted by :meth:`_solve_fast`."""
        n = self.n
        buf = np.zeros((2 * n, 8))
        A, T, jn = buf[:, :6].reshape(n, 2, 6), buf[:, 7].reshape(n, 2), np.zeros(_NV)
        self._kernel(jn, A, T, 1.0, 0, self._F, self._I)
        freeze = getattr(self._kernel, "disable_compile", None)
        if freeze is not None:
            freeze()

    def constraints(self, A: np.ndarray, T: np.ndarray, T_max) -> tuple[np.ndarray, np.ndarray]:
        """(C, d) with C jerk <= d the rows of eq. (27), h floored at h_floor (views into buffers)."""
        p = self.params
        np.matmul(T[:, None, :], A, out=self._C3)  # T_i^T A_i
        self.C *= 2.0
        np.multiply(T, T, out=self._TT2)
        TT = self._TT2.sum(axis=1)
        h_raw = np.square(T_max) - TT
        np.maximum(h_raw, p.h_floor, out=self.h)
        np.subtract(p.alpha_T * self.h, p.gamma_T / self.h, out=self.d)
        self._TT, self._h_raw = TT, h_raw
        self._r_valid = False
        return self.C, self.d

    def radii(self) -> np.ndarray:
        """Discrete-guard radii r_i = sqrt(||T_i||^2 + min(alpha_T dt, 1) h_i) (computed on demand)."""
        if not self._r_valid:
            k = min(self.params.alpha_T * self.params.dt, 1.0)
            np.sqrt(np.maximum(self._TT + k * self._h_raw, 0.0), out=self.r)
            self._r_valid = True
        return self.r

    def predicted(self, A, T, jerk) -> np.ndarray:
        """T_i + dt A_i jerk, (n_r, 2)."""
        Tn = self._Tn
        np.matmul(A.reshape(2 * self.n, 6), jerk, out=Tn.reshape(2 * self.n))
        Tn *= self.params.dt
        Tn += T
        return Tn

    def _qp(self, m: int):
        """Solve rows [:m]. The jerk is scaled to O(1) and rows normalised (paper rows ~1e2, guard cuts
        ~1e-2), so that absolute solver tolerances mean the same thing for every row and back-end.
        ``"fast"``: the fast path's own solver (:func:`aerial_station.qp_dense.qp_solve`) on the same rows."""
        sv = self.params.solver
        C, d = self.C_all[:m], self.d_all[:m]
        sc = max(1.0, float(np.abs(self.f / self.Ws).max()))
        rn = np.sqrt(np.einsum("ij,ij->i", C, C))
        np.maximum(rn, 1e-12, out=rn)
        Cs = C * (sc / rn)[:, None]
        ds = d / rn
        fs = self.f / sc
        if sv == "fast":
            y, status, _, _ = qp_dense.solve_qp(self.Ws, fs, Cs, ds)
            return (sc * y if status == "ok" else None), status
        import qpsolvers

        opts = SOLVER_OPTIONS.get(sv, {})
        args = (qp_matrix(self.H, sv), fs, qp_matrix(Cs, sv), ds)
        with warnings.catch_warnings():  # a stalled solve is reported through the result, not warnings
            warnings.simplefilter("ignore")
            y = qpsolvers.solve_qp(*args, solver=sv, **opts)
            if y is None and opts:  # tight tolerances can stall an interior-point method: retry at defaults
                y = qpsolvers.solve_qp(*args, solver=sv)
        return (None if y is None else sc * y), "ok"

    def _excess(self, A, T, jerk) -> np.ndarray:
        """||T_i + dt A_i jerk|| - r_i per rotor (> 0: outside the discrete-CBF disk)."""
        Tn = self.predicted(A, T, jerk)
        np.multiply(Tn, Tn, out=self._TT2)
        return np.sqrt(self._TT2.sum(axis=1)) - self.radii()

    def _seed_metric(self) -> list:
        """Per rotor (s00, s01, s10, s11) of (dt A_i) W_s^-1 (dt A_i)^T, from ``_Adt`` (= dt A)."""
        Adt = self._Adt.reshape(self.n, 2, 6)
        np.multiply(Adt, self._iWs_arr, out=self._AdtW)
        np.matmul(self._AdtW, Adt.transpose(0, 2, 1), out=self._S)
        return self._S.reshape(self.n, 4).tolist()

    def _add_cuts(self, A, T, excess, m: int, seed: bool = False) -> int:
        """Append the tangent cut n^T (T_i + dt A_i j) <= r_i - guard_tol for every rotor outside its disk,
        n along the predicted thrust, or (``seed``: the first cuts) along :func:`seed_direction`."""
        idx = np.flatnonzero(excess > 0.0)
        k = idx.size
        if k == 0 or m + k > self.C_all.shape[0]:
            return m
        Tn = self._Tn[idx]
        if seed:
            np.multiply(A.reshape(2 * self.n, 6), self.params.dt, out=self._Adt)
            S, r = self._seed_metric(), self.radii()
            nvec = np.array([seed_direction(S[i], u[0], u[1], r[i])
                             for i, u in zip(idx.tolist(), Tn.tolist(), strict=True)])
        else:
            nvec = Tn / np.sqrt(np.sum(Tn * Tn, axis=1))[:, None]
        np.einsum("ki,kij->kj", nvec, A[idx], out=self.C_all[m : m + k])
        self.C_all[m : m + k] *= self.params.dt
        self.d_all[m : m + k] = np.maximum(self.r[idx] - self.params.guard_tol, 0.0) - np.sum(nvec * T[idx], 1)
        return m + k

    def _nominal_is_safe(self, jerk_nom, A, T, T_max) -> bool:
        """Scalar check that jerk_nom satisfies eq. (27) and the discrete guard for every rotor (then it is
        the exact minimiser and no QP is needed). Same inequalities as the QP rows, fewer NumPy calls."""
        p = self.params
        Aj = (A.reshape(2 * self.n, 6) @ jerk_nom).tolist()
        Tl = T.ravel().tolist()
        if isinstance(T_max, float | int):
            Tm2 = [float(T_max) * float(T_max)] * self.n
        else:
            Tm2 = np.broadcast_to(np.square(T_max), (self.n,)).tolist()
        a_T, g_T, hf, dt = p.alpha_T, p.gamma_T, p.h_floor, p.dt
        k = min(a_T * dt, 1.0)
        for i in range(self.n):
            tc, ts, ac, as_ = Tl[2 * i], Tl[2 * i + 1], Aj[2 * i], Aj[2 * i + 1]
            TT = tc * tc + ts * ts
            h_raw = Tm2[i] - TT
            h = h_raw if h_raw > hf else hf
            if 2.0 * (tc * ac + ts * as_) > a_T * h - g_T / h:
                return False
            if p.guard_cuts:
                nc, ns = tc + dt * ac, ts + dt * as_
                nn, r2 = nc * nc + ns * ns, TT + k * h_raw
                if nn > r2:
                    r = math.sqrt(max(r2, 0.0))
                    if math.sqrt(nn) > r:
                        return False
        return True

    def solve(self, jerk_nom, A, T, T_max, jerk_fallback=None) -> SaturationResult:
        if self._fast and "_qp" not in self.__dict__:
            return self._solve_fast(jerk_nom, A, T, T_max, jerk_fallback)
        # generic path (also "fast" with an instance-level _qp: fault injection replaces the QP solver)
        self.constraints(A, T, T_max)
        p, r = self.params, self.result
        r.status = "ok"
        np.multiply(-self.Ws, jerk_nom, out=self.f)
        m = self.n
        x = jerk_nom
        r.guard_violation = 0.0
        if p.guard_cuts:  # first cuts at the rotors the nominal jerk would push out of their disk
            m = self._add_cuts(A, T, self._excess(A, T, x), m, seed=True)
        for rnd in range(p.guard_cuts + 1):
            if rnd > 0 or m > self.n or (self.C @ x > self.d).any():
                try:
                    x, r.status = self._qp(m)
                except Exception as exc:  # a failed solve is data, not an exception in the loop
                    x, r.status = None, f"error: {type(exc).__name__}"
                if x is None or not np.all(np.isfinite(x)):
                    return self._fail(jerk_fallback, m)
            if p.guard_cuts == 0:
                break
            excess = self._excess(A, T, x)
            r.guard_violation = max(excess.max().item(), 0.0)
            if rnd == p.guard_cuts or r.guard_violation <= 0.0:
                break
            m = self._add_cuts(A, T, excess, m)
        self.jerk[:] = x
        r.feasible, r.n_constraints = True, m
        r.active = bool(np.any(np.abs(self.jerk - jerk_nom) > 1e-9 * (1.0 + np.abs(jerk_nom))))
        return r

    def _solve_fast(self, jerk_nom, A, T, T_max, jerk_fallback) -> SaturationResult:
        """:meth:`solve` for ``solver = "fast"``: one call of :func:`_solve_kernel` (rows, seeds, cuts, rounds
        and QPs, on the preallocated workspaces); the result codes map to ``status`` strings."""
        if isinstance(T_max, _SCALARS):
            tm, vec = float(T_max), 0
        else:
            self._tm2[:] = np.broadcast_to(np.square(T_max), (self.n,))
            tm, vec = 0.0, 1
        F, I = self._F, self._I  # noqa: E741
        try:
            code, m, gv, active = self._kernel(jerk_nom, A, T, tm, vec, F, I)
        except (TypeError, ValueError):  # not float64 arrays of the frozen signature's types: convert
            try:
                code, m, gv, active = self._kernel(_writable_f64(jerk_nom), _writable_f64(A), _writable_f64(T),
                                                   tm, vec, F, I)
            except (TypeError, ValueError):
                code, m, gv, active = _BAD_INPUT, self.n, 0.0, True
        r = self.result
        r.guard_violation, r.n_constraints = gv, m
        if code:
            r.status = _STATUS[code]
            return self._fail(jerk_fallback, m)
        r.active, r.feasible, r.status = active, True, "ok"
        return r

    @property
    def C_all(self) -> np.ndarray:
        """Rows of the last QP (:attr:`SaturationResult.n_constraints` of them): C_all jerk <= d_all. After a fast
        solve rows [:n_r] are always this period's eq. (27) rows; the cuts only if a QP ran (when jerk_nom was
        already safe none are built)."""
        return self._C_all

    @property
    def d_all(self) -> np.ndarray:
        return self._d_all

    def _fail(self, jerk_fallback, m: int) -> SaturationResult:
        r = self.result
        if r.status == "ok":
            r.status = "infeasible or solver failed"
        self.jerk[:] = 0.0 if jerk_fallback is None else jerk_fallback
        if not np.all(np.isfinite(self.jerk)):
            self.jerk[:] = 0.0
        r.active, r.feasible, r.n_constraints = True, False, m
        return r
