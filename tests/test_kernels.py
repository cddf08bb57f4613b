"""Kernel cross-checks (the Rust suite adds trace, symmetry, dipole and finite-difference
identities):

- cuboid demagnetizing tensor, volume-averaged by Gauss quadrature <> Aharoni (1998) closed
  form of rectangular-prism demagnetizing factors, several aspect ratios;
- cuboid magnet field <> magpylib (independent implementation), random points inside and
  outside, rotated magnets;
- sphere magnet <> magpylib Sphere;
- field gradient <> central differences of the field.
"""

import magpylib as magpy
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ferrox as fx
from ferrox.kernels import cuboid_demag_tensor
from ferrox.validation.reference import aharoni_dz, volume_average_nzz


def test_aharoni_closed_form_cube_is_one_third():
    assert aharoni_dz(1.0, 1.0, 1.0) == pytest.approx(1 / 3, abs=1e-14)


@pytest.mark.parametrize("size", [(1.0, 1.0, 1.0), (2.0, 1.0, 0.5), (1.0, 1.0, 4.0), (5.0, 3.0, 0.2), (0.3, 0.7, 2.5)])
def test_volume_average_matches_aharoni(size):
    ref = aharoni_dz(*(np.asarray(size) / 2))
    avg = volume_average_nzz(size)
    # The integrand is bounded with log-singular derivatives at the edges; composite
    # Gauss-Legendre with 24 x 6 nodes per axis reaches ~1e-6 (checked against 12 x 6 below).
    coarse = volume_average_nzz(size, panels=12)
    assert abs(avg - coarse) < 2e-5
    assert avg == pytest.approx(ref, abs=2e-5)


def test_centre_factor_of_cube_is_one_third():
    n = cuboid_demag_tensor(np.zeros((1, 3)), (0.01, 0.01, 0.01))[0]
    np.testing.assert_allclose(n, [1 / 3, 1 / 3, 1 / 3, 0, 0, 0], atol=1e-15)


def _random_points(rng, n, scale):
    return (rng.random((n, 3)) - 0.5) * scale


@pytest.mark.parametrize("rotated", [False, True])
def test_cuboid_magnet_field_matches_magpylib(rng, rotated):
    size = np.array([0.01, 0.006, 0.004])
    center = np.array([0.001, -0.002, 0.003])
    J = np.array([0.3, -0.5, 1.1])
    R = Rotation.from_euler("xyz", [20, -35, 50], degrees=True) if rotated else Rotation.identity()
    # magpylib: polarization is given in the magnet's own frame
    mp = magpy.magnet.Cuboid(polarization=R.inv().apply(J), dimension=size, position=center, orientation=R)
    fm = fx.CuboidMagnet(center=center, size=size, polarization=J, rotation=R.as_matrix())
    # half the points within the magnet's own extent (many inside), half around it
    pts = center + np.vstack([R.apply(_random_points(rng, 2000, 1.0) * size), _random_points(rng, 2000, 0.04)])
    sys = fx.MagneticSystem(sources=[fm])
    sol = sys.solve()
    H_ref = mp.getH(pts)
    B_ref = mp.getB(pts)
    H = sol.H(pts)
    B = sol.B(pts)
    scale_H = np.abs(J).max() / fx.MU0
    # same closed form evaluated independently; rounding in the corner sums ~1e-12
    np.testing.assert_allclose(H, H_ref, rtol=0, atol=1e-9 * scale_H)
    np.testing.assert_allclose(B, B_ref, rtol=0, atol=1e-9 * np.abs(J).max())
    # inside points are part of the sample
    inside = np.all(np.abs(R.inv().apply(pts - center)) < size / 2, axis=1)
    assert inside.sum() > 1000


def test_sphere_magnet_matches_magpylib(rng):
    J = np.array([0.2, 0.0, -0.7])
    mp = magpy.magnet.Sphere(polarization=J, diameter=0.004, position=(0, 0, 0.001))
    sol = fx.MagneticSystem(sources=[fx.SphereMagnet(center=(0, 0, 0.001), radius=0.002, polarization=J)]).solve()
    pts = _random_points(rng, 2000, 0.02)
    np.testing.assert_allclose(sol.B(pts), mp.getB(pts), atol=1e-12)
    np.testing.assert_allclose(sol.H(pts), mp.getH(pts), atol=1e-12 / fx.MU0)


def test_field_gradient_matches_finite_differences(rng):
    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01, 0.008, 0.006), polarization=(0.2, 0.4, 1.0),
                             rotation=Rotation.from_euler("z", 30, degrees=True).as_matrix())
    coil = fx.BoxConductor(center=(0.03, 0, 0), size=(0.002, 0.002, 0.02), current_density=(0, 0, 1e7))
    ball = fx.SphereMagnet(center=(0, 0.03, 0), radius=0.003, polarization=(0, 0, 0.5))
    sol = fx.MagneticSystem(sources=[magnet, coil, ball]).solve()
    pts = np.array([[0.012, 0.011, 0.009], [0.02, -0.01, 0.004], [0.03, 0.003, 0.0], [0.005, 0.03, 0.006]])
    G = sol.gradient(pts)
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (sol.H(pts + e) - sol.H(pts - e)) / (2 * h)
        # central differences: O(h^2) truncation ~1e-7 relative at these distances (measured
        # at most 3.5e-8 of the largest entry, 2026-12-21); round-off eps |H| / h is ~1e-12
        np.testing.assert_allclose(G[:, :, k], fd, rtol=1e-6, atol=1e-6 * np.abs(G).max())
