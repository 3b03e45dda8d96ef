"""Interaction filter (eq. 13-21): CBF-QP keeping tracking errors inside soft bounds.

Decision z = [xi_1 (6); delta (7)], delta = [d_x^-, d_x^+, d_y^-, d_y^+, d_z^-, d_z^+, d_R] >= 0.
Position (eq. 16):  v_1i <= v_i + a_p (e_pi + e_M) + d_i^-,   v_1i >= v_i + a_p (e_pi - e_M) - d_i^+.
Attitude (eq. 20):  a^T Omega_1 + d_R >= beta,  a = 2 Psi^T E(Psi)^T e_R,  beta = 2 e_R^T E(Psi) Om - a_R h_R.
Cost (eq. 21): 1/2 ||xi_1 - xi_c||^2_We + 1/2 ||delta||^2_Wd, W_e and W_delta diagonal.

Solvers: ``"fast"`` (default) is the exact closed form: with diagonal weights the position part splits
into three scalar problems (clip towards the violated bound, the slack taking Wd/(We+Wd) of the step)
and the attitude part is a single halfspace projection in the W_e metric with the slack penalty,
lambda = (beta - a^T Om_c) / (a^T W^-1 a + 1/w_R) >= 0. When e_R = 0 then a = 0 and beta < 0, so the
constraint is inactive and nothing divides by zero. Any qpsolvers name (``"clarabel"``, ``"daqp"``...)
builds and solves the same QP through qpsolvers. The closed form runs as the numba kernel
``interaction_closed_form`` of :mod:`aerial_station.core_kernels` (also called by the core's fused kernel);
``_solve_closed_form`` is the same solution in NumPy vector form (fallback of the qpsolvers path).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from aerial_station import core_kernels as ck
from teleop.config import doc

Vec6 = tuple[float, float, float, float, float, float]
Vec7 = tuple[float, float, float, float, float, float, float]


# tight tolerances so that the generic path agrees with the closed form and the fast path: at 1e-11 / 1e-9
# Clarabel's residual error still tipped the discrete guard's cut decisions (2e-6 N over the benchmark
# run); at 1e-12 / 1e-10 the whole step agrees to ~3e-7 (benchmarks/bench_aerial.py checks <= 1e-6)
SOLVER_OPTIONS = {
    "clarabel": {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-10, "max_iter": 400},
}
SPARSE_SOLVERS = {"clarabel", "osqp", "scs", "ecos", "highs", "piqp", "proxqp", "qpalm", "gurobi", "mosek"}


def qp_matrix(M: np.ndarray, solver: str):
    """Dense matrix as the solver prefers it (CSC for sparse back-ends, avoiding conversion warnings)."""
    if solver in SPARSE_SOLVERS:
        from scipy import sparse

        return sparse.csc_matrix(M)
    return M


@dataclass(frozen=True)
class InteractionFilterParams:
    e_p_max: tuple[float, float, float] = field(
        default=(0.025, 0.025, 0.025), metadata=doc("position-error bounds e_p^M per axis [m] (paper V.A)")
    )
    theta_R_deg: float = field(default=5.0, metadata=doc("attitude-error radius theta_R [deg] (paper V.A)"))
    alpha_p: float = field(default=10.0, metadata=doc("position CBF rate alpha_p [1/s]"))
    alpha_R: float = field(default=10.0, metadata=doc("attitude CBF rate alpha_R [1/s]"))
    W_e: Vec6 = field(default=(1.0, 1.0, 1.0, 1.0, 1.0, 1.0), metadata=doc("diag of W_e (command deviation)"))
    W_delta: Vec7 = field(
        default=(0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25),
        metadata=doc("diag of W_delta (slack penalty; small keeps the bounds loose)"),
    )
    solver: str = field(default="fast", metadata=doc('"fast" (closed form) or a qpsolvers solver name'))

    def __post_init__(self) -> None:
        if min(self.W_e) <= 0 or min(self.W_delta) <= 0:
            raise ValueError("W_e and W_delta must be positive")
        if min(self.e_p_max) <= 0 or self.theta_R_deg <= 0:
            raise ValueError("error bounds must be positive")


@dataclass
class InteractionResult:
    xi: np.ndarray  # xi_1* (6,)
    slack: np.ndarray  # delta* (7,)
    active: bool = False  # some constraint changed the command
    feasible: bool = True  # solver succeeded (False: the closed-form solution is returned)
    status: str = "ok"


def attitude_constraint(R: np.ndarray, R_d: np.ndarray, omega: np.ndarray, theta_R: float, alpha_R: float):
    """(a, beta, e_R) such that eq. (20) reads a^T Omega_1 + delta_R >= beta."""
    Psi = R.T @ R_d
    M = Psi - Psi.T
    e_R = np.array([0.5 * M[1, 2], 0.5 * M[2, 0], 0.5 * M[0, 1]])
    E = 0.5 * (np.trace(Psi) * np.eye(3) - Psi.T)  # eq. (18)
    g = 2.0 * (e_R @ E)  # row 2 e_R^T E(Psi)
    a = g @ Psi
    beta = g @ omega - alpha_R * (theta_R * theta_R - e_R @ e_R)
    return a, beta, e_R


class InteractionFilter:
    def __init__(self, params: InteractionFilterParams | None = None, *, buffer=None):
        """``buffer``: optional (13,) float64 array for [xi_1*; delta*] (default a new one)."""
        self.params = p = params or InteractionFilterParams()
        self.e_M = np.array(p.e_p_max, dtype=float)
        self.theta_R = np.deg2rad(p.theta_R_deg)
        self.We = np.array(p.W_e, dtype=float)
        self.Wd = np.array(p.W_delta, dtype=float)
        self.frac_lo = self.Wd[1:6:2] / (self.We[:3] + self.Wd[1:6:2])  # lower bound (slack d^+)
        self.frac_hi = self.Wd[0:6:2] / (self.We[:3] + self.Wd[0:6:2])  # upper bound (slack d^-)
        self.inv_We_R = 1.0 / self.We[3:]
        # kernel parameters (layout: aerial_station.core_kernels)
        self._prm = np.array([p.alpha_p, p.alpha_R, self.theta_R, *self.e_M, *self.frac_hi, *self.frac_lo,
                              *self.inv_We_R, 1.0 / float(self.Wd[6])], dtype=float)
        assert self._prm.shape == (ck.N_IF_PRM,)
        self._z = ck.buffer(buffer, (13,))  # [xi_1*; delta*]: one write per solve
        self.xi = self._z[:6]
        self.slack = self._z[6:]
        self.result = InteractionResult(self.xi, self.slack)
        z3, R0 = np.zeros(3), np.eye(3)  # warm-up: compile or load the kernel now, not in the loop
        ck.interaction_closed_form(np.zeros(6), z3, z3, R0, z3, z3, R0, self._prm, self._z.copy())
        if p.solver != "fast":
            import qpsolvers

            if p.solver not in qpsolvers.available_solvers:
                raise ValueError(f"QP solver {p.solver!r} not available: {qpsolvers.available_solvers}")
            self._P = np.diag(np.concatenate([self.We, self.Wd]))
            self._Gm = np.zeros((7, 13))
            self._h = np.zeros(7)
            self._q = np.zeros(13)
            for i in range(3):
                self._Gm[2 * i, i], self._Gm[2 * i, 6 + 2 * i] = 1.0, -1.0  # v <= U + d^-
                self._Gm[2 * i + 1, i], self._Gm[2 * i + 1, 7 + 2 * i] = -1.0, -1.0  # -v <= -L + d^+
            self._Gm[6, 12] = -1.0
            self._lb = np.concatenate([np.full(6, -np.inf), np.zeros(7)])
            self._opts = SOLVER_OPTIONS.get(p.solver, {})

    def bounds(self, p, v, p_d):
        """(L, U): eq. (16) bounds on v_1 with zero slack."""
        base = v + self.params.alpha_p * (p - p_d)
        span = self.params.alpha_p * self.e_M
        return base - span, base + span

    def solve(self, xi_c, p, v, R, omega, p_d, R_d) -> InteractionResult:
        if self.params.solver == "fast":
            return self._solve_fast(xi_c, p, v, R, omega, p_d, R_d)
        L, U = self.bounds(p, v, p_d)
        a, beta, _ = attitude_constraint(R, R_d, omega, self.theta_R, self.params.alpha_R)
        if self.params.solver == "fast":
            return self._solve_closed_form(xi_c, L, U, a, beta)
        return self._solve_qp(xi_c, L, U, a, beta)

    def _solve_fast(self, xi_c, p, v, R, omega, p_d, R_d) -> InteractionResult:
        """The closed form of :meth:`_solve_closed_form` as one kernel call (the function the core's fused
        kernel runs: :func:`aerial_station.core_kernels.interaction_closed_form`)."""
        ok, active = ck.interaction_closed_form(xi_c, p, v, R, omega, p_d, R_d, self._prm, self._z)
        if not ok:
            raise ValueError("InteractionFilter.solve: expected xi_c (6,), 3-vectors and 3 x 3 rotations")
        r = self.result
        r.active, r.feasible, r.status = active, True, "ok"
        return r

    def _solve_closed_form(self, xi_c, L, U, a, beta) -> InteractionResult:
        v_c = xi_c[:3]
        over = np.maximum(v_c - U, 0.0)  # violation of the upper bound
        under = np.maximum(L - v_c, 0.0)  # violation of the lower bound
        self.xi[:3] = v_c - self.frac_hi * over + self.frac_lo * under
        self.slack[0:6:2] = (1.0 - self.frac_hi) * over  # d^- = v_1 - U
        self.slack[1:6:2] = (1.0 - self.frac_lo) * under  # d^+ = L - v_1
        Om_c = xi_c[3:]
        gap = beta - a @ Om_c
        if gap > 0.0:
            Wa = self.inv_We_R * a
            lam = gap / (a @ Wa + 1.0 / self.Wd[6])
            self.xi[3:] = Om_c + lam * Wa
            self.slack[6] = lam / self.Wd[6]
        else:
            self.xi[3:] = Om_c
            self.slack[6] = 0.0
        r = self.result
        r.active = bool(gap > 0.0 or over.any() or under.any())
        r.feasible, r.status = True, "ok"
        return r

    def _solve_qp(self, xi_c, L, U, a, beta) -> InteractionResult:
        import qpsolvers

        self._q[:6] = -self.We * xi_c
        self._h[0:6:2] = U
        self._h[1:6:2] = -L
        self._Gm[6, 3:6] = -a
        self._h[6] = -beta
        r = self.result
        r.status = "ok"
        try:
            z = qpsolvers.solve_qp(
                qp_matrix(self._P, self.params.solver), self._q, qp_matrix(self._Gm, self.params.solver),
                self._h, lb=self._lb, solver=self.params.solver, **self._opts
            )
        except Exception as exc:  # a failed solve is data, not an exception in the loop
            z, r.status = None, f"error: {type(exc).__name__}"
        if z is None or not np.all(np.isfinite(z)):
            status = r.status if r.status != "ok" else "solver failed"
            self._solve_closed_form(xi_c, L, U, a, beta)  # fallback: the exact closed form
            r.feasible, r.status = False, status
            return r
        self.xi[:] = z[:6]
        self.slack[:] = np.maximum(z[6:], 0.0)
        r.feasible, r.status = True, "ok"
        r.active = bool(np.any(np.abs(self.xi - xi_c) > 1e-9))
        return r
