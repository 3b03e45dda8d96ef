import numpy as np
import pytest
from aerial_plant import kkt_residual

from aerial_station.feedback import FeedbackFilter
from aerial_station.interaction_filter import InteractionFilter, InteractionFilterParams, attitude_constraint
from teleop.lie import exp_so3, rot_y


def qp_matrices(f: InteractionFilter, xi_c, p, v, R, omega, p_d, R_d):
    """The QP of eq. (21) built independently: z = [xi_1; delta], G z <= h (slack >= 0 included)."""
    L, U = f.bounds(p, v, p_d)
    a, beta, _ = attitude_constraint(R, R_d, omega, f.theta_R, f.params.alpha_R)
    P = np.diag(np.concatenate([f.We, f.Wd]))
    q = np.concatenate([-f.We * xi_c, np.zeros(7)])
    G, h = np.zeros((14, 13)), np.zeros(14)
    for i in range(3):
        G[2 * i, i], G[2 * i, 6 + 2 * i], h[2 * i] = 1, -1, U[i]
        G[2 * i + 1, i], G[2 * i + 1, 7 + 2 * i], h[2 * i + 1] = -1, -1, -L[i]
    G[6, 3:6], G[6, 12], h[6] = -a, -1, -beta
    G[7:, 6:] = -np.eye(7)
    return P, q, G, h


def random_case(rng, scale=1.0):
    R = exp_so3(rng.normal(size=3))
    R_d = R @ exp_so3(rng.uniform(0, 0.3) * scale * rng.normal(size=3))
    xi_c = rng.normal(size=6) * 0.5
    return dict(
        xi_c=xi_c, p=rng.normal(size=3) * 0.03 * scale, v=xi_c[:3] + rng.normal(size=3) * 0.2 * scale,
        R=R, omega=rng.normal(size=3) * 0.5, p_d=np.zeros(3), R_d=R_d,
    )


def random_params(rng):
    return InteractionFilterParams(
        W_e=tuple(rng.uniform(0.2, 3.0, 6)), W_delta=tuple(rng.uniform(0.05, 3.0, 7)),
        alpha_p=float(rng.uniform(1, 20)), alpha_R=float(rng.uniform(1, 20)),
    )


def test_closed_form_satisfies_kkt_on_random_cases():
    rng = np.random.default_rng(0)
    n_active = 0
    for k in range(3000):
        f = InteractionFilter(random_params(rng) if k % 10 == 0 else None)
        case = random_case(rng, scale=float(rng.uniform(0.2, 3)))
        r = f.solve(**case)
        z = np.concatenate([r.xi, r.slack])
        P, q, G, h = qp_matrices(f, **case)
        viol, stat = kkt_residual(P, q, G, h, z)
        assert viol < 1e-9 and stat < 1e-7
        n_active += r.active
    assert 300 < n_active < 2900  # both regimes exercised


@pytest.mark.parametrize("solver", ["clarabel", "daqp"])
def test_closed_form_equals_qpsolvers(solver):
    rng = np.random.default_rng(1)
    for _ in range(300):
        params = random_params(rng)
        fast = InteractionFilter(params)
        slow = InteractionFilter(InteractionFilterParams(**{**params.__dict__, "solver": solver}))
        case = random_case(rng, scale=float(rng.uniform(0.2, 3)))
        a = fast.solve(**case)
        xa, sa = a.xi.copy(), a.slack.copy()
        b = slow.solve(**case)
        assert b.feasible
        assert np.allclose(xa, b.xi, atol=1e-6)
        assert np.allclose(sa, b.slack, atol=1e-4 if solver == "clarabel" else 1e-8)  # IPM: slacks ~1e-5


def test_inside_bounds_passes_command_exactly_and_zero_feedback():
    rng = np.random.default_rng(2)
    f, fb = InteractionFilter(), FeedbackFilter()
    for _ in range(500):
        R = exp_so3(rng.normal(size=3))
        R_d = R @ exp_so3(np.deg2rad(1.0) * rng.uniform(-1, 1, 3) / np.sqrt(3))  # |e_R| < theta_R
        p = rng.uniform(-0.01, 0.01, 3)  # |e_p| < e^M
        xi_c = rng.uniform(-0.05, 0.05, 6)
        v = xi_c[:3].copy()  # tracking the commanded velocity
        omega = R.T @ R_d @ xi_c[3:]
        r = f.solve(xi_c, p, v, R, omega, np.zeros(3), R_d)
        assert not r.active
        assert np.array_equal(r.xi, xi_c) and np.all(r.slack == 0)
        w = fb.compute(np.eye(6), R, r.xi, xi_c, np.zeros(6), np.zeros(6))
        assert np.all(w.total_world == 0)


def test_zero_attitude_error_is_not_degenerate():
    f = InteractionFilter()
    xi_c = np.array([0, 0, 0, 0.3, -0.2, 0.1])
    for R in (np.eye(3), rot_y(np.pi / 2)):
        r = f.solve(xi_c, np.zeros(3), np.zeros(3), R, np.ones(3), np.zeros(3), R)
        assert np.all(np.isfinite(r.xi)) and np.array_equal(r.xi[3:], xi_c[3:]) and r.slack[6] == 0


@pytest.mark.parametrize("R", [np.eye(3), rot_y(np.pi / 2)])
def test_position_correction_signs(R):
    """Pushed towards +x -> v_1 raised (feedback +x); blocked while commanding +x -> v_1 lowered (-x)."""
    f, fb = InteractionFilter(), FeedbackFilter()
    G = np.zeros((6, 6))
    G[:3, :3] = 3.2 * R.T
    G[3:, 3:] = np.diag([0.06, 0.06, 0.11])
    pushed = f.solve(np.zeros(6), np.array([0.1, 0, 0]), np.zeros(3), R, np.zeros(3), np.zeros(3), R)
    assert pushed.xi[0] > 0 and pushed.slack[1] > 0  # lower bound (slack d_x^+) active
    assert fb.compute(G, R, pushed.xi, np.zeros(6), np.zeros(6), np.zeros(6)).total_world[0] > 0
    xi_c = np.array([0.3, 0, 0, 0, 0, 0])
    blocked = f.solve(xi_c, np.array([-0.1, 0, 0]), np.zeros(3), R, np.zeros(3), np.zeros(3), R)
    assert blocked.xi[0] < xi_c[0] and blocked.slack[0] > 0
    w = fb.compute(G, R, blocked.xi, xi_c, np.zeros(6), np.zeros(6)).total_world
    assert w[0] < 0 and np.allclose(w[1:], 0, atol=1e-12)


def test_attitude_correction_rotates_back_towards_bound():
    """Vehicle rotated by +20 deg about z from the desired attitude (held there): the filter turns the
    desired frame towards the vehicle, i.e. Omega_1 gets a +z component."""
    f = InteractionFilter()
    R = exp_so3(np.array([0, 0, np.deg2rad(20)]))
    r = f.solve(np.zeros(6), np.zeros(3), np.zeros(3), R, np.zeros(3), np.zeros(3), np.eye(3))
    assert r.active and r.xi[5] > 0 and abs(r.xi[3]) < 1e-12 and abs(r.xi[4]) < 1e-12


def test_scalar_fast_path_equals_vector_closed_form():
    rng = np.random.default_rng(5)
    f = InteractionFilter()
    for _ in range(2000):
        case = random_case(rng, scale=float(rng.uniform(0.2, 3)))
        r = f.solve(**case)
        xa, sa, act = r.xi.copy(), r.slack.copy(), r.active
        L, U = f.bounds(case["p"], case["v"], case["p_d"])
        a, beta, _ = attitude_constraint(case["R"], case["R_d"], case["omega"], f.theta_R, f.params.alpha_R)
        r2 = f._solve_closed_form(case["xi_c"], L, U, a, beta)
        assert np.allclose(xa, r2.xi, atol=1e-12) and np.allclose(sa, r2.slack, atol=1e-12)
        assert act == r2.active
