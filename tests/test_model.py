"""Physics facts of the default CSTR (equations 11-13)."""

import numpy as np
import pytest

from exotherm.model import CSTRParams, jacobian, rhs, steady_state
from exotherm.model.dynamics import action_from_coolant, coolant_temperature, rate_constant


def test_steady_state_near_classic_operating_point():
    p = CSTRParams()
    ca, Tc = steady_state(359.6, p)
    assert ca == pytest.approx(0.340, abs=2e-3)
    assert Tc == pytest.approx(298.1, abs=0.2)
    dca, dT = rhs(ca, 359.6, Tc, p)
    assert abs(dca) < 1e-12 and abs(dT) < 1e-9


def test_steady_state_is_open_loop_unstable():
    p = CSTRParams()
    ca, _ = steady_state(359.6, p)
    J = np.array(jacobian(ca, 359.6, p)).reshape(2, 2)
    eig = np.linalg.eigvals(J).real
    assert eig.max() == pytest.approx(3.4, abs=0.1)
    assert eig.min() < 0


def test_analytic_jacobian_matches_finite_differences():
    p = CSTRParams()
    for ca, T, Tc in [(0.5, 350.0, 300.0), (0.1, 450.0, 250.0), (0.9, 340.0, 380.0)]:
        J = np.array(jacobian(ca, T, p)).reshape(2, 2)
        eps = np.array([1e-7, 1e-5])
        num = np.zeros((2, 2))
        for j in range(2):
            dx = np.zeros(2)
            dx[j] = eps[j]
            fp = np.array(rhs(ca + dx[0], T + dx[1], Tc, p))
            fm = np.array(rhs(ca - dx[0], T - dx[1], Tc, p))
            num[:, j] = (fp - fm) / (2 * eps[j])
        np.testing.assert_allclose(J, num, rtol=1e-5, atol=1e-6)


def test_rate_constant_and_actuator_map():
    p = CSTRParams()
    assert rate_constant(350.0, p) == pytest.approx(7.2e10 * np.exp(-8750.0 / 350.0))
    assert coolant_temperature(-1.0, p) == 240.0
    assert coolant_temperature(1.0, p) == 380.0
    assert coolant_temperature(0.0, p) == 310.0
    assert action_from_coolant(coolant_temperature(0.3, p), p) == pytest.approx(0.3)


@pytest.mark.parametrize("field,value", [("q", 0.0), ("V", -1.0), ("k0", float("nan")), ("Tc_min", 400.0),
                                         ("UA", float("inf"))])
def test_invalid_params_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        CSTRParams(**{field: value})


def test_params_replace_rejects_unknown_field():
    with pytest.raises(ValueError, match="bogus"):
        CSTRParams().replace(bogus=1.0)
