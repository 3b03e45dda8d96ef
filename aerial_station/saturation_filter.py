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

Solvers: ``"fast"`` (default) returns jerk_nom when it already satisfies every constraint (then it is
the exact minimiser) and otherwise calls DAQP directly (jerk scaled to O(1), rows normalised so that
absolute tolerances mean the same for paper rows and cuts), through one preallocated DAQP workspace per
row count (``daqp.Model``: update + cold solve). Its rows and the per-rotor arithmetic stay on Python floats
in the thrust-increment space u_i = dt A_i jerk (eq. 25): a row is (rotor i, g, s) meaning g^T u_i <= s,
normalised with the 2 x 2 Gram block (dt A_i)(dt A_i)^T (which is also the seed metric when W_s = I), and
only the rows added in a round are mapped to jerk space (one matmul); ``C_all``/``d_all`` are written when
first read. It adds the same rows and cuts in the same rounds as the generic path. Any qpsolvers name
(``"clarabel"``...) solves the same QP through qpsolvers. If the QP is infeasible or the solver fails the
result is flagged (``feasible = False``) and ``jerk`` is the caller's fallback (default: zero jerk,
i.e. keep the current desired acceleration); it is always finite and nothing raises.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from aerial_station.interaction_filter import SOLVER_OPTIONS, qp_matrix
from teleop.config import doc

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
    solver: str = field(default="fast", metadata=doc('"fast" (check + DAQP) or a qpsolvers solver name'))

    def __post_init__(self) -> None:
        if self.h_floor <= 0 or self.T_c1 <= 0 or self.T_c2 <= 0 or min(self.W_s) <= 0:
            raise ValueError("h_floor, T_c1, T_c2 and W_s must be positive")
        if self.alpha_T < 0 or self.gamma_T < 0 or not (math.isfinite(self.T_margin) and self.T_margin >= 0):
            raise ValueError("alpha_T, gamma_T and T_margin must be >= 0")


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


def seed_direction(S, x0: float, x1: float, r: float, iters: int = 2) -> tuple[float, float]:
    """Unit normal of the first guard cut of a rotor whose nominal prediction u0 = (x0, x1) lies outside its
    disk ||u|| <= r: the direction of the point on the disk that this rotor alone reaches with the least
    W_s-weighted change of jerk. With ``S`` = (s00, s01, s10, s11) = (dt A_i) W_s^-1 (dt A_i)^T that point
    is u(mu) = (I + mu S)^-1 u0 with ||u(mu)|| = r, mu >= 0 (Newton on 1/||u||, nearly linear in mu; the
    direction needs no more than a few iterations). Falls back to u0 / ||u0|| (the plain cutting-plane
    normal) if r <= 0 or the result is not finite."""
    n0 = math.hypot(x0, x1)
    if not r > 0.0:
        return x0 / n0, x1 / n0
    s00, s01, _, s11 = S
    mu, ux, uy, nu = 0.0, x0, x1, n0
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


class SaturationFilter:
    def __init__(self, params: SaturationFilterParams | None = None, n_rotors: int = 6):
        self.params = p = params or SaturationFilterParams()
        self.n = n_rotors
        self._m_max = m_max = n_rotors * (2 + p.guard_cuts)  # paper rows + cuts before the first and after each solve
        self.Ws = np.array(p.W_s, dtype=float)
        self.H = np.diag(self.Ws)
        self._C_all = np.zeros((m_max, 6))  # rows 0..n-1: c_i = 2 A_i^T T_i (eq. 27); then guard cuts
        self._d_all = np.zeros(m_max)
        self.C = self._C_all[:n_rotors]
        self._C3 = self.C.reshape(n_rotors, 1, 6)  # view: T_i^T A_i lands in C
        self._TT2 = np.zeros((n_rotors, 2))
        self._r_valid = False
        self.d = self._d_all[:n_rotors]
        self.h = np.zeros(n_rotors)
        self.r = np.zeros(n_rotors)  # discrete-guard radii
        self.f = np.zeros(6)
        self.jerk = np.zeros(6)
        self._Tn = np.zeros((n_rotors, 2))
        self._blower = np.full(m_max, -1e30)
        self._sense = np.zeros(m_max, dtype=np.int32)
        self._AdtW = np.zeros((n_rotors, 2, 6))
        self._S = np.zeros((n_rotors, 2, 2))
        self._Adt = np.zeros((2 * n_rotors, 6))  # dt A (rows 2i, 2i+1: rotor i)
        self._iWs_arr = 1.0 / self.Ws
        self._pend_m = 0  # rows of the last fast solve not yet written to C_all/d_all (see _flush)
        self.result = SaturationResult(self.jerk)
        if p.solver == "fast":
            import daqp

            self._unit_W = bool(np.all(self.Ws == 1.0))
            self._Adt3 = self._Adt.reshape(n_rotors, 2, 6)
            self._Adt3T = self._Adt3.transpose(0, 2, 1)
            self._G2 = np.zeros((n_rotors, 2, 2))
            self._G2l: list = []
            self._x = np.zeros(6)
            self._sc = 1.0
            self._degenerate = False
            self._rb: list = []  # rows of the current solve: rotor i, g, s (g^T u_i <= s), s / ||row||
            self._g0: list = []
            self._g1: list = []
            self._s: list = []
            self._dsl: list = []
            self._pend_d: list = []
            self._mq = 0  # rows already in _Cs_all
            # DAQP rows, scaled as in _qp's generic branch; _Gm[k] = (sc / ||row||) g in rotor i's columns
            self._Gm = np.zeros((m_max, 2 * n_rotors))
            self._Cs_all = np.zeros((m_max, 6))
            self._ds_all = np.zeros(m_max)
            self._fs = np.zeros(6)
            self._neg_Ws = -self.Ws
            # one DAQP workspace per row count, allocated once: update + solve costs a fraction of a
            # daqp.solve call (which allocates and parses settings every time). Set up with non-zero rows:
            # DAQP's setup sets zero rows aside and update does not revisit that, so a QP that has a zero
            # row goes through daqp.solve instead (see _qp_fast)
            self._daqp_solve = daqp.solve
            dummy = np.tile(np.eye(6), (m_max // 6 + 1, 1))
            self._models = []
            for m in range(m_max + 1):
                mdl = None
                if m >= n_rotors:
                    mdl = daqp.Model()
                    mdl.setup(self.H, self._fs, dummy[:m], np.ones(m), self._blower[:m], self._sense[:m])
                self._models.append(mdl)
        else:
            import qpsolvers

            if p.solver not in qpsolvers.available_solvers:
                raise ValueError(f"QP solver {p.solver!r} not available: {qpsolvers.available_solvers}")

    def constraints(self, A: np.ndarray, T: np.ndarray, T_max) -> tuple[np.ndarray, np.ndarray]:
        """(C, d) with C jerk <= d the rows of eq. (27), h floored at h_floor (views into buffers)."""
        p = self.params
        self._flush()  # rows of an earlier fast solve first: the paper rows below replace its rows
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
        The fast path (:meth:`_qp_fast`) returns (u = dt A jerk as a list, status) instead of the jerk."""
        sv = self.params.solver
        if sv == "fast":
            return self._qp_fast(m)
        C, d = self.C_all[:m], self.d_all[:m]
        sc = max(1.0, float(np.abs(self.f / self.Ws).max()))
        rn = np.sqrt(np.einsum("ij,ij->i", C, C))
        np.maximum(rn, 1e-12, out=rn)
        Cs = C * (sc / rn)[:, None]
        ds = d / rn
        fs = self.f / sc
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
        if self.params.solver == "fast":
            return self._solve_fast(jerk_nom, A, T, T_max, jerk_fallback)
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
        """:meth:`solve` for ``solver = "fast"``: the same rows, cuts and rounds as the generic path. The
        per-rotor arithmetic runs on Python floats (2-vectors: far cheaper than small NumPy calls) and no
        QP is solved when jerk_nom is already safe. Every row acts on one rotor's u_i = dt A_i jerk
        (eq. 25): it is kept as (i, g, s) meaning g^T u_i <= s, normalised from the 2 x 2 Gram block
        (dt A_i)(dt A_i)^T, and turned into DAQP's jerk-space row with one matmul per round (:meth:`_qp_fast`)."""
        p, r, n = self.params, self.result, self.n
        A2 = A.reshape(2 * n, 6)
        Aj = (A2 @ jerk_nom).tolist()
        Tl = T.ravel().tolist()
        if isinstance(T_max, float | int):
            Tm2 = [float(T_max) * float(T_max)] * n
        else:
            Tm2 = np.broadcast_to(np.square(T_max), (n,)).tolist()
        a_T, g_T, hf, dt, cuts = p.alpha_T, p.gamma_T, p.h_floor, p.dt, p.guard_cuts
        k = min(a_T * dt, 1.0)
        sqrt = math.sqrt
        d = [0.0] * n
        rad = [0.0] * n
        out = []  # (rotor, predicted thrust) outside its disk at jerk_nom
        paper_violated = False
        for i in range(n):
            tc, ts, ac, as_ = Tl[2 * i], Tl[2 * i + 1], Aj[2 * i], Aj[2 * i + 1]
            TT = tc * tc + ts * ts
            h_raw = Tm2[i] - TT
            h = h_raw if h_raw > hf else hf
            d[i] = di = a_T * h - g_T / h  # eq. (27) right-hand side, h floored (eq. 24)
            if 2.0 * (tc * ac + ts * as_) > di:  # eq. (27) row i
                paper_violated = True
            if cuts:
                ri = TT + k * h_raw
                rad[i] = ri = sqrt(ri) if ri > 0.0 else 0.0
                nc, ns = ac * dt + tc, as_ * dt + ts
                nn = sqrt(nc * nc + ns * ns)
                if nn - ri > 0.0:
                    out.append((i, nc, ns, nn))
        if not paper_violated and not out:  # jerk_nom satisfies every row: it is the exact minimiser
            self.jerk[:] = jerk_nom
            self._pend_m = 0
            r.active, r.feasible, r.status, r.guard_violation, r.n_constraints = False, True, "ok", 0.0, n
            return r

        Adt = self._Adt
        np.multiply(A2, dt, out=Adt)  # u = dt A jerk (eq. 25)
        np.matmul(self._Adt3, self._Adt3T, out=self._G2)  # (dt A_i)(dt A_i)^T: row norms in jerk space
        self._G2l = self._G2.reshape(n, 4).tolist()
        self._sc = sc = max(1.0, max(map(abs, jerk_nom.tolist())))  # jerk scaled to O(1) for DAQP
        np.multiply(self._neg_Ws, jerk_nom, out=self._fs)
        self._fs /= sc
        self._Gm[: len(self._s)] = 0.0  # the rows of the previous solve
        self._mq = 0
        self._degenerate = False
        for lst in (self._rb, self._g0, self._g1, self._s, self._dsl):
            lst.clear()
        self._pend_m, self._pend_d = n, d
        row = self._add_row
        for i in range(n):  # eq. (27): T_i^T u_i <= d_i dt / 2
            row(i, Tl[2 * i], Tl[2 * i + 1], d[i] * dt * 0.5)
        r.status = "ok"
        r.guard_violation = 0.0
        if out:  # first cuts along seed_direction (as the generic path), S_i = (dt A_i) W_s^-1 (dt A_i)^T
            S = self._G2l if self._unit_W else self._seed_metric()
            for j, (i, nc, ns, _) in enumerate(out):
                uc, us = seed_direction(S[i], nc, ns, rad[i])
                out[j] = (i, uc, us, 1.0)
        m = self._add_cuts_fast(Tl, rad, out, n)
        for rnd in range(cuts + 1):
            if rnd > 0 or m > n or paper_violated:
                try:
                    u, r.status = self._qp(m)
                except Exception as exc:  # a failed solve is data, not an exception in the loop
                    u, r.status = None, f"error: {type(exc).__name__}"
                if u is None:
                    self._pend_m = m
                    return self._fail(jerk_fallback, m)
            if not cuts:
                break
            out.clear()
            worst = 0.0
            for i in range(n):  # predicted thrust T_i + dt A_i jerk against the guard disk
                nc, ns = u[2 * i] + Tl[2 * i], u[2 * i + 1] + Tl[2 * i + 1]
                nn = sqrt(nc * nc + ns * ns)
                e = nn - rad[i]
                if e > 0.0:
                    out.append((i, nc, ns, nn))
                    if e > worst:
                        worst = e
            r.guard_violation = worst
            if rnd == cuts or worst <= 0.0:
                break
            m = self._add_cuts_fast(Tl, rad, out, m)
        self._pend_m = m
        x = self._x
        self.jerk[:] = x
        r.feasible, r.n_constraints = True, m
        r.active = any(abs(a - b) > 1e-9 * (1.0 + abs(b)) for a, b in zip(x.tolist(), jerk_nom.tolist(), strict=True))
        return r

    def _add_row(self, i: int, g0: float, g1: float, s: float) -> None:
        """Row g^T u_i <= s (u_i = dt A_i jerk): its DAQP form, (sc / rn) g in the row's two columns of the
        (m, 2 n_r) selector ``_Gm`` and s / rn, rn = ||(dt A_i)^T g|| (from the 2 x 2 Gram block)."""
        G = self._G2l[i]
        rn2 = g0 * g0 * G[0] + 2.0 * g0 * g1 * G[1] + g1 * g1 * G[3]
        rn = math.sqrt(rn2) if rn2 > 0.0 else 0.0
        if rn < 1e-12:  # a row the jerk cannot change
            rn = 1e-12
            self._degenerate = True
        k = len(self._s)
        f = self._sc / rn
        Gk = self._Gm[k]
        Gk[2 * i], Gk[2 * i + 1] = g0 * f, g1 * f
        self._rb.append(i)
        self._g0.append(g0)
        self._g1.append(g1)
        self._s.append(s)
        self._dsl.append(s / rn)

    def _add_cuts_fast(self, Tl, rad, out, m: int) -> int:
        """:meth:`_add_cuts` on Python floats: the cut n^T (T_i + u_i) <= r_i - guard_tol as the row
        n^T u_i <= max(r_i - guard_tol, 0) - n^T T_i (n = predicted thrust / ``nn``)."""
        k = len(out)
        if k == 0 or m + k > self._m_max:
            return m
        tol, row = self.params.guard_tol, self._add_row
        for i, nc, ns, nn in out:
            uc, us = nc / nn, ns / nn
            rv = rad[i] - tol
            row(i, uc, us, (rv if rv > 0.0 else 0.0) - (uc * Tl[2 * i] + us * Tl[2 * i + 1]))
        return m + k

    def _qp_fast(self, m: int):
        """Fast path of :meth:`_qp`: rows [:m] to jerk space (only the rows added since the last round), solved by
        DAQP through a preallocated workspace per row count (daqp.solve if a row is zero: DAQP's workspace
        update does not revisit rows set aside as zero at setup). The jerk goes to ``_x``; returns
        (u = dt A jerk as a list, status) or (None, status)."""
        m0 = self._mq
        Cs, ds = self._Cs_all, self._ds_all
        if m > m0:
            np.matmul(self._Gm[m0:m], self._Adt, out=Cs[m0:m])
            ds[m0:m] = self._dsl[m0:m]
            self._mq = m
        sense = self._sense[:m]
        if self._degenerate:
            y, _, flag, _ = self._daqp_solve(self.H, self._fs, Cs[:m], ds[:m], self._blower[:m], sense)
        else:  # cold start (sense = 0): the same solve as daqp.solve, without its allocations
            mdl = self._models[m]
            mdl.update(f=self._fs, A=Cs[:m], bupper=ds[:m], sense=sense)
            y, _, flag, _ = mdl.solve()
        if flag != 1:
            return None, f"daqp exitflag {flag}"
        x = self._x
        np.multiply(y, self._sc, out=x)
        u = (self._Adt @ x).tolist()
        if not math.isfinite(sum(u)):
            return None, "daqp: non-finite solution"
        return u, "ok"

    def _flush(self) -> None:
        """Write the rows of the last fast solve (paper rows c_i = 2 A_i^T T_i, d_i and the guard cuts
        dt A_i^T n, in jerk space) into ``C_all``/``d_all`` on first access, not in the 200 Hz path."""
        m, self._pend_m = self._pend_m, 0
        if not m:
            return
        n, Adt, dt = self.n, self._Adt, self.params.dt
        for k in range(m):
            b, sc = self._rb[k], (2.0 / dt if k < n else 1.0)
            self._C_all[k] = (sc * self._g0[k]) * Adt[2 * b] + (sc * self._g1[k]) * Adt[2 * b + 1]
            self._d_all[k] = sc * self._s[k]
        self.d[:] = self._pend_d

    @property
    def C_all(self) -> np.ndarray:
        """Rows of the last QP (:attr:`SaturationResult.n_constraints` of them): C_all jerk <= d_all. On the
        fast path only after a solve that ran a QP (when jerk_nom was already safe no rows are built: call
        :meth:`constraints` for this period's eq. (27) rows)."""
        self._flush()
        return self._C_all

    @property
    def d_all(self) -> np.ndarray:
        self._flush()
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
