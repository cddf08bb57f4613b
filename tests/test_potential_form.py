"""The reduced scalar-potential form of a lattice body (`ferrox._core.PotentialForm`, and the
system's `method="potential"`; docs/benchmarks.md "Other unknowns on the same lattice"),
cross-checked against:

- the numpy study of the same form (`benchmarks/magnetic_faces.py --soft-iron`, its own
  kernels and scipy's GMRES): the soft-iron cube's mean M_z at n = 4, chi 999;
- the cell-constant solver (`method="fft"`): the two discretizations approach one moment,
  the potential form above (112.10 against 112.07 kA/m at 64^3), so their gap must shrink with
  the lattice;
- the iteration count the form is for: at most 15 GMRES iterations at n = 4, chi 999, with
  no preconditioner (the study's 14), and no growth from 8^3 to 16^3 cells or from chi 999
  to 99999.
"""

import numpy as np
import pytest

import ferrox as fx
import ferrox._core as core

MAGNET = dict(center=(0, 0, 0), size=(0.01,) * 3, polarization=(0, 0, 1.0))
CORNER = np.array([-0.005, -0.005, 0.010])  # the iron cube's lowest corner [m]


def potential_mean_mz(n, chi):
    applied = fx.MagneticSystem([fx.CuboidMagnet(**MAGNET)]).unsolved()
    form = core.PotentialForm(np.ones((n, n, n), bool), 0.01 / n, CORNER, chi)
    centres, axes = form.faces()
    h = applied.H(centres)
    m, iterations, residual = form.solve(h[np.arange(len(axes)), axes], tolerance=1e-8)
    assert residual < 1e-8
    return m[:, 2].mean(), iterations


def cell_constant_mean_mz(n, chi):
    iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01,) * 3, chi=chi, cells=(n, n, n))
    sol = fx.MagneticSystem([fx.CuboidMagnet(**MAGNET)], [iron]).solve(method="fft", tolerance=1e-10)
    return sol.magnetization()[:, 2].mean()


def test_soft_iron_matches_the_numpy_study_in_few_iterations():
    mz, its = potential_mean_mz(4, 999.0)
    # the study's 112.693 kA/m (docs/benchmarks.md); the two kernels' quadratures differ by up
    # to 2e-4 on a cell-face pair, which moves the moment by ~1e-5
    assert abs(mz / 1e3 - 112.693) < 0.005
    assert its <= 15


def test_the_gap_to_the_cell_constant_solver_closes_with_the_lattice():
    gaps = [potential_mean_mz(n, 999.0)[0] - cell_constant_mean_mz(n, 999.0) for n in (4, 8)]
    # the study: 3.89 and 1.17 kA/m, the potential form above at both
    assert gaps[0] > 0 and gaps[1] > 0
    assert gaps[1] < 0.4 * gaps[0]


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="chi"):
        core.PotentialForm(np.ones((2, 2, 2), bool), 1e-3, np.zeros(3), -1.0)
    with pytest.raises(ValueError, match="mask"):
        core.PotentialForm(np.zeros((2, 2, 2), bool), 1e-3, np.zeros(3), 10.0)
    with pytest.raises(ValueError, match="origin"):
        core.PotentialForm(np.ones((2, 2, 2), bool), 1e-3, np.zeros(2), 10.0)
    form = core.PotentialForm(np.ones((2, 2, 2), bool), 1e-3, np.zeros(3), 10.0)
    with pytest.raises(ValueError, match="h0"):
        form.solve(np.zeros(3))


def test_system_method_potential_by_fft_matches_the_study_at_ten_cells():
    # method="potential" on the SoftBlock: 10^3 cells and 600 surface faces, so the product
    # by G is the FFT convolution (above AUTO_DENSE_ELEMENTS = 1000); the study's dense numpy
    # form gives 111.908 kA/m in 19 iterations at n = 10 (docs/benchmarks.md), the tolerance
    # as at n = 4 (the kernels' quadratures differ by up to 2e-4 on a cell-face pair)
    iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01,) * 3, chi=999.0, cells=(10, 10, 10))
    sol = fx.MagneticSystem([fx.CuboidMagnet(**MAGNET)], [iron]).solve(method="potential", tolerance=1e-8)
    assert sol.report["method"] == "Potential"
    assert abs(sol.magnetization()[:, 2].mean() / 1e3 - 111.908) < 0.005
    # the count the form is for: the study's 19, with no preconditioner (the cell-constant
    # solver's CG with the circulant needs 36 here)
    assert sol.report["iterations"] <= 20
    assert sol.report["relative_residual"] < 1e-8


def test_system_method_potential_iterations_do_not_grow_with_the_lattice_or_chi():
    # the cube in a uniform field: GMRES without preconditioner to 1e-8 took 18-20 iterations
    # from 8^3 to 30^3 cells at chi 999 and 99999 (docs/benchmarks.md); here 8^3 and 16^3 at
    # chi 999 and 99999, at most 21 each, and the moment M_z / H0 rising with n toward the
    # continuum cube's (3.594 / 3.609 at 8 cells, chi 999 / 99999: the study's table)
    counts, means = {}, {}
    for chi in (999.0, 99999.0):
        for n in (8, 16):
            iron = fx.SoftBlock(center=(0, 0, 0), size=(0.01,) * 3, chi=chi, cells=(n, n, n))
            sol = fx.MagneticSystem([], [iron], applied_H=(0, 0, 1.0)).solve(method="potential", tolerance=1e-8)
            counts[chi, n] = sol.report["iterations"]
            means[chi, n] = sol.magnetization()[:, 2].mean()
    assert max(counts.values()) <= 21, counts
    assert abs(means[999.0, 8] - 3.5941) < 2e-4 and abs(means[99999.0, 8] - 3.6088) < 2e-4, means
    assert means[999.0, 16] > means[999.0, 8] and means[99999.0, 16] > means[99999.0, 8]


def test_system_method_potential_with_two_materials_approaches_the_cell_constant_solver():
    # a cube whose lower half has chi 9 and upper half chi 999 in the magnet's field: the two
    # discretizations (harmonic-mean fluxes between the halves here, cell-constant M there)
    # must converge to one moment, so their gap must shrink with the lattice (no reference
    # value exists for this body; the gap's shrinking is the check)
    def both(n):
        chi = np.full((n, n, n), 999.0)
        chi[:, :, : n // 2] = 9.0
        iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01,) * 3, chi=chi, cells=(n, n, n))
        system = fx.MagneticSystem([fx.CuboidMagnet(**MAGNET)], [iron])
        p = system.solve(method="potential", tolerance=1e-8)
        f = system.solve(method="fft", tolerance=1e-10)
        return p.magnetization()[:, 2].mean(), f.magnetization()[:, 2].mean(), p.report["iterations"]

    # measured: gaps 2.91 / 0.37 kA/m at n = 4 / 12 (0.14 at 20)
    (p4, f4, _), (p12, f12, its) = both(4), both(12)
    assert abs(p12 - f12) < 0.5 * abs(p4 - f4), (p4, f4, p12, f12)
    # the contrast of 111 between the halves: 87 GMRES iterations at n = 12 without the
    # scaling by 1 / chi, 29 with it (28 / 30 at 8 / 20), against 20 for one chi
    assert its <= 32


def test_system_method_potential_refuses_what_it_cannot_solve():
    a = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01,) * 3, chi=999.0, cells=(2, 2, 2))
    b = fx.SoftBlock(center=(0, 0, 0.0301), size=(0.01,) * 3, chi=999.0, cells=(2, 2, 2))
    with pytest.raises(ValueError, match="method.*not by whole cells"):
        fx.MagneticSystem([fx.CuboidMagnet(**MAGNET)], [a, b]).solve(method="potential")
    flat = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01, 0.01, 0.005), chi=999.0, cells=(2, 2, 2))
    with pytest.raises(ValueError, match="method.*not cubes"):
        fx.MagneticSystem([fx.CuboidMagnet(**MAGNET)], [flat]).solve(method="potential")
