"""Linearization, discretization and the report's rank results."""

import numpy as np
import pytest

from hw import linear, model


def test_eq14_matrices(report):
    sys = linear.linearize(report, "report3")
    a_expected = np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0]], float)
    b_expected = np.array([[0, 0], [0, report.K1], [report.K2, 0]])
    # the Jacobian is exact; only floating-point noise remains
    np.testing.assert_allclose(sys.A, a_expected, atol=1e-12)
    np.testing.assert_allclose(sys.B, b_expected, atol=1e-12)


def test_eq23a_matrices(report):
    sys = linear.linearize(report, "report6")
    a = np.zeros((6, 6))
    a[0, 1] = a[2, 3] = a[4, 5] = 1.0
    a[5, 0] = report.K3
    b = np.zeros((6, 2))
    b[1, 1], b[3, 0] = report.K1, report.K2
    np.testing.assert_allclose(sys.A, a, atol=1e-12)
    np.testing.assert_allclose(sys.B, b, atol=1e-12)


def test_controllability_eq15(report):
    res = linear.controllability(linear.linearize(report, "report3"))
    assert res.rank == 3 and res.full  # section 3.1: rank(C) = 3


def test_observability_gyro_only_section_4_3(report):
    sys = linear.linearize(report, "report6")
    res = linear.observability(sys.A, linear.imu_output_matrix(gyro_only=True),
                               list(model.STATE_NAMES[:6]))
    # section 4.3: e and lambda are not observable from the gyro alone
    assert res.rank == 4
    assert set(res.weak_states) == {"e", "lambda"}


def test_observability_imu_section_4_5(report):
    sys = linear.linearize(report, "report6")
    res = linear.observability(sys.A, linear.imu_output_matrix(), list(model.STATE_NAMES[:6]))
    # section 4.5: with the accelerometer angles only lambda remains unobserved
    assert res.rank == 5
    assert res.weak_states == ("lambda",)


def test_discretization_section_5_1(report):
    sysd = linear.discretize(linear.linearize(report, "report6"), 0.002)
    ad, bd = np.asarray(sysd.A), np.asarray(sysd.B)
    # the report prints A_d, B_d to two significant digits
    assert ad[0, 1] == pytest.approx(0.002) and ad[2, 3] == pytest.approx(0.002)
    assert ad[5, 0] == pytest.approx(0.0012, abs=5e-5)
    assert bd[1, 1] == pytest.approx(0.0011, abs=5e-5)
    assert bd[3, 0] == pytest.approx(0.00018, abs=5e-6)
    # exact ZOH of a double integrator: B_d row of p is K1 T^2 / 2
    assert bd[0, 1] == pytest.approx(report.K1 * 0.002**2 / 2, rel=1e-9)


def test_zoh_against_control_c2d(report, rng):
    a = rng.normal(size=(4, 4))
    b = rng.normal(size=(4, 2))
    import control
    ref = control.c2d(control.ss(a, b, np.eye(4), 0), 0.01, "zoh")
    ad, bd = linear.c2d_zoh(a, b, 0.01)
    # two matrix-exponential implementations: agree to rounding
    np.testing.assert_allclose(ad, ref.A, atol=1e-12)
    np.testing.assert_allclose(bd, ref.B, atol=1e-12)


def test_damping_and_lag_enter_full_model(report):
    p = report.with_(d_p=0.01, tau_m=0.1)
    sys = linear.linearize(p, "full")
    assert sys.nstates == 8
    assert sys.A[1, 1] == pytest.approx(-0.01 / p.J_p)
    assert sys.A[6, 6] == pytest.approx(-10.0)
    # report models stay lag-free even when the rig has a lag
    assert linear.linearize(p, "report6").nstates == 6
