"""Tondu-Lopez FAM against analytic limits and a second formula (Gaylord)."""

import math

import casadi as ca
import pytest

from orv_ocp.physics.fam import (MAGIC_ANGLE, TonduLopezFAM, free_strain, free_strain_polynomial,
                                 free_strain_slope)

SEED = TonduLopezFAM(math.radians(33), 4.76e-3, 0.2)


def test_volume_at_rest_is_the_cylinder():
    assert float(SEED.volume(0.0)) == pytest.approx(math.pi * 4.76e-3**2 * 0.2, rel=1e-12)


@pytest.mark.parametrize("angle_deg", [20, 33, 45])
def test_force_at_rest_is_gaylords(angle_deg):
    # Gaylord (1958): F = P b^2 (3 cos^2 t - 1) / (4 pi n^2), thread length b, n turns,
    # with r0 = b sin(t) / (2 pi n). Written from b and n, not from a and b of Tondu-Lopez.
    theta = math.radians(angle_deg)
    turns, pressure = 3.0, 4e5
    thread = 2 * math.pi * turns * 4.76e-3 / math.sin(theta)
    gaylord = pressure * thread**2 * (3 * math.cos(theta) ** 2 - 1) / (4 * math.pi * turns**2)
    fam = TonduLopezFAM(theta, 4.76e-3, 0.2)
    assert float(fam.force(pressure, 0.0)) == pytest.approx(gaylord, rel=1e-12)


def test_force_vanishes_at_max_strain():
    eps = SEED.max_strain
    assert eps == pytest.approx(1 - 1 / (math.sqrt(3) * math.cos(math.radians(33))), rel=1e-12)
    assert abs(float(SEED.force(6e5, eps))) < 1e-9
    assert float(SEED.force(6e5, eps - 0.01)) > 0 > float(SEED.force(6e5, eps + 0.01))


def test_magic_angle():
    assert math.degrees(MAGIC_ANGLE) == pytest.approx(54.7356, abs=1e-4)
    assert TonduLopezFAM(MAGIC_ANGLE, 4.76e-3, 0.2).max_strain == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("eps", [-0.1, 0.0, 0.1, 0.25])
def test_volume_gradient_is_force_over_pressure(eps):
    # virtual work P dV = F dx, with the derivative taken by CasADi from V(eps) itself
    x = ca.SX.sym("x")
    dvdx = ca.Function("d", [x], [ca.jacobian(SEED.volume(x / SEED.length), x)])
    assert float(dvdx(eps * SEED.length)) == pytest.approx(float(SEED.force(5e5, eps)) / 5e5, rel=1e-12)


def test_free_strain_fit():
    root = 29.5e3
    assert abs(float(free_strain_polynomial(root))) < 1e-3
    assert float(free_strain(1e4)) == 0.0 and float(free_strain_slope(1e4)) == 0.0
    assert float(free_strain(1e6)) == pytest.approx(0.38, abs=0.01)   # MODEL.md: 0.38 at 1 MPa
    p = ca.SX.sym("p")
    slope = ca.Function("s", [p], [ca.jacobian(free_strain_polynomial(p), p)])
    for pressure in (1e5, 3e5, 6e5):
        assert float(free_strain_slope(pressure)) == pytest.approx(float(slope(pressure)), rel=1e-12)
        assert float(free_strain_slope(pressure)) > 0    # monotone on the fit's range
