"""Biot-Savart of box conductors:
- a long straight box <> mu0 I / (2 pi r) (line current; square cross-section corrections are
  O((a/r)^4), finite length O((r/L)^2));
- a circular coil built of boxes <> the round coil's axis field by quadrature of the
  loop formula, converging with the number of segments;
- a rectangular coil's centre field <> the thin-wire formula for a rectangular loop.
"""

import numpy as np
import pytest
import ferrox as fx
from ferrox.validation.reference import rectangular_loop_centre_B, round_coil_axis_B


def test_long_conductor_is_line_current():
    I, a, L = 100.0, 1e-3, 10.0
    wire = fx.BoxConductor(center=(0, 0, 0), size=(a, a, L), current_density=(0, 0, I / a ** 2))
    sol = fx.MagneticSystem(sources=[wire]).solve()
    for r in (0.005, 0.01, 0.03):
        pts = np.array([[r, 0, 0], [0, r, 0], [-r / np.sqrt(2), r / np.sqrt(2), 0]])
        H = sol.H(pts)
        Hphi = np.linalg.norm(H, axis=1)
        expected = I / (2 * np.pi * r)
        # (r/L)^2 <= 1e-5 and (a/r)^4 <= 2e-3 at r = 5 mm (square section: octupole term)
        np.testing.assert_allclose(Hphi, expected, rtol=2e-3 * (0.005 / r) ** 4 + 2e-5)
        # direction: azimuthal, right-handed about +z
        phi_hat = np.cross([0, 0, 1.0], pts / r)
        np.testing.assert_allclose(np.einsum("ij,ij->i", H, phi_hat), Hphi, rtol=1e-12)
    # inside: Ampere's law for a uniform round wire does not apply to a square, but the field
    # at the centre is zero by symmetry
    assert np.linalg.norm(sol.H([0, 0, 0])) < 1e-9 * I / a


def test_circular_coil_axis_field_converges_to_round_coil():
    R, w, h, I = 0.02, 0.002, 0.003, 500.0
    zs = [0.0, 0.01, 0.03]
    ref = np.array([round_coil_axis_B(z, R, w, h, I) for z in zs])
    def err(n, layers):
        coil = fx.CircularCoil(center=(0, 0, 0), radius=R, width=w, height=h, current=I, segments=n, layers=layers)
        B = fx.MagneticSystem(sources=[coil]).solve().B(np.array([[0, 0, z] for z in zs]))
        np.testing.assert_allclose(B[:, :2], 0, atol=1e-12)
        return np.abs(B[:, 2] / ref - 1).max()

    # Polygon of n chords: O(1/n^2) (measured ratio 3.9 for 24 -> 48 with 4 layers) ...
    e24, e48, e96 = err(24, 4), err(48, 4), err(96, 4)
    assert 3.0 < e24 / e48 < 5.0
    # ... down to a floor O((w / (layers R))^2): one layer 1.7e-3, four layers ~1e-4
    # (measured 4.6e-4 at 96 segments and 1.3e-4 at 384 with four layers)
    assert err(384, 1) > 1e-3
    assert e96 < 6e-4


def test_rectangular_coil_centre_field():
    # thin-wire rectangular loop along the conductors' centre lines
    lx, ly, w, h, I = 0.04, 0.02, 0.0005, 0.0005, 10.0
    coil = fx.RectangularCoil(center=(0, 0, 0), inner=(lx, ly), width=w, height=h, current=I)
    B = fx.MagneticSystem(sources=[coil]).solve().B([0, 0, 0])
    expected = rectangular_loop_centre_B((lx + w) / 2, (ly + w) / 2, I)  # wire centre lines
    # finite section and corner quadrants: O((w / ly)^2), measured 2.0e-5 at w = 0.5 mm and
    # 3.2e-6 at 0.2 mm (docs/validation.md)
    assert B[2] == pytest.approx(expected, rel=1e-4)
    assert abs(B[0]) < 1e-12 and abs(B[1]) < 1e-12
