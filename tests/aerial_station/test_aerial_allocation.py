import numpy as np

from aerial_station.allocation import Allocation
from aerial_station.vehicle import VehicleParams, load_vehicle, rotor_geometry
from teleop.lie import GRAVITY


def test_default_vehicle_file_matches_dataclass_defaults():
    assert load_vehicle() == VehicleParams()


def test_B_Bpinv_is_identity_on_wrenches():
    al = Allocation(VehicleParams())
    assert np.linalg.matrix_rank(al.B) == 6
    rng = np.random.default_rng(0)
    for _ in range(100):
        w = rng.normal(size=6) * [5, 5, 30, 1, 1, 1]
        assert np.allclose(al.B @ (al.B_pinv @ w), w, atol=1e-10)


def test_rotor_round_trip():
    al = Allocation(VehicleParams())
    rng = np.random.default_rng(1)
    for _ in range(100):
        w = rng.normal(size=6) * [5, 5, 30, 1, 1, 1]
        thrust, tilt = al.wrench_to_rotors(w)
        assert np.all(thrust >= 0)
        assert np.allclose(al.rotors_to_wrench(thrust, tilt), w, atol=1e-10)
        t2, a2 = al.wrench_to_rotors(al.rotors_to_wrench(thrust, tilt))
        assert np.allclose(t2, thrust, atol=1e-10)
        assert np.allclose(np.angle(np.exp(1j * (a2 - tilt)))[thrust > 1e-6], 0.0, atol=1e-8)


def test_level_hover_is_equal_untilted_thrust():
    v = VehicleParams()
    al = Allocation(v)
    thrust, tilt = al.wrench_to_rotors(np.array([0, 0, v.mass * GRAVITY, 0, 0, 0]))
    assert np.allclose(thrust, v.mass * GRAVITY / 6)
    assert np.allclose(tilt, 0.0, atol=1e-12)


def test_E_i_Bpinv_selects_rotor_rows():
    al = Allocation(VehicleParams())
    w = np.arange(6.0)
    assert np.allclose(al.B_pinv_rotors @ w, al.planar_thrusts(w))


def test_geometry_rotor1_at_30deg_and_alternating_spin():
    g = rotor_geometry(VehicleParams())
    assert np.allclose(g.r[0], 0.32 * np.array([np.cos(np.pi / 6), np.sin(np.pi / 6), 0]))
    assert np.allclose(g.spin, [1, -1, 1, -1, 1, -1])
