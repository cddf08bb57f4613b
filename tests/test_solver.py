"""Interaction solve, cross-checked against:

- a lone cell in a uniform field <> chi / (1 + N chi), N the centre factor (self term erratum);
- a sphere of lattice cubes <> the analytic sphere 3 chi / (3 + chi) H0 (first-order convergence
  of the staircase, order asserted);
- dense LU <> dense GMRES <> FFT-GMRES (same system, three solvers), and the FFT operator <>
  the dense operator (self-check);
- Kelvin force on cells <> Maxwell-stress surface integral of the same solution;
- the soft-iron block near a magnet <> magpylib-material-response (B at points, cell
  polarizations) and magpylib.getFT (force), at equal subdivision.
"""

import math

import magpylib as magpy
import magpylib_material_response as mmr  # noqa: F401
import numpy as np
import pytest
from magpylib_material_response.demag import apply_demag
from magpylib_material_response.meshing import mesh_Cuboid

import ferrox as fx
from ferrox.kernels import cuboid_demag_tensor
from ferrox.validation.reference import lattice_sphere_chi, maxwell_force


@pytest.mark.parametrize("chi", [0.5, 3.0, 999.0])
@pytest.mark.parametrize("size", [(1e-3, 1e-3, 1e-3), (2e-3, 1e-3, 0.5e-3)])
def test_lone_cell_in_uniform_field(chi, size):
    H0 = np.array([300.0, -200.0, 1000.0])
    cell = fx.SoftBlock(center=(0, 0, 0), size=size, chi=chi)
    sol = fx.MagneticSystem(bodies=[cell], applied_H=H0).solve()
    N = cuboid_demag_tensor(np.zeros((1, 3)), size)[0][:3]  # centre factors, diagonal
    # the centre factors in closed form (half-sides a, b, c; e.g. Aharoni's point function at
    # the centre): N_zz = (2 / pi) atan(a b / (c sqrt(a^2 + b^2 + c^2))), cyclic for x and y
    a, b, c = (0.5 * s for s in size)
    r = math.sqrt(a * a + b * b + c * c)
    N_ref = [2 / math.pi * math.atan(q1 * q2 / (q0 * r)) for q0, q1, q2 in ((a, b, c), (b, c, a), (c, a, b))]
    np.testing.assert_allclose(N, N_ref, rtol=1e-13)
    expected = chi * H0 / (1 + N * chi)
    # a 3x3 solve: exact to rounding
    np.testing.assert_allclose(sol.magnetization(cell)[0], expected, rtol=1e-12)
    if size[0] == size[1] == size[2]:
        np.testing.assert_allclose(expected, chi / (1 + chi / 3) * H0, rtol=1e-14)


def _sphere_block(n, chi, radius=0.5e-3):
    return fx.SoftBlock(center=(0, 0, 0), size=(2 * radius,) * 3, chi=lattice_sphere_chi(n, chi), cells=(n, n, n))


def test_lattice_sphere_converges_to_analytic_first_order():
    chi, H0 = 3.0, 1000.0
    ref = 3 * chi / (3 + chi) * H0
    ns = [8, 12, 16, 24, 32]
    errs = []
    for n in ns:
        block = _sphere_block(n, chi)
        sol = fx.MagneticSystem(bodies=[block], applied_H=(0, 0, H0)).solve("fft", tolerance=1e-10)
        M = sol.magnetization(block)
        c = sol.element_centers(block)
        centre = np.argmin(np.linalg.norm(c, axis=1))
        errs.append(abs(M[centre, 2] / ref - 1))
        # J = mu0 M: the API's polarization; empty cells stay unmagnetized
        np.testing.assert_allclose(sol.polarization(block), fx.MU0 * M)
        assert np.all(M[lattice_sphere_chi(n, chi).transpose(2, 1, 0).ravel() == 0] == 0)
    order = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    # The staircase surface moves by O(h), so the centre field converges at first order;
    # measured 1.03 from n = 8 to 64 (docs/validation.md). The band 0.8-1.2 allows the
    # staircase's irregularity.
    assert 0.8 < order < 1.2, (order, errs)
    assert errs[-1] < 0.014  # measured 1.29e-2 at n = 32
    assert all(b < a for a, b in zip(errs, errs[1:]))


def test_sphere_as_element_set_equals_sphere_as_block():
    # the same cells given as particles (dense path) and as a masked block (FFT path)
    n, chi, R = 10, 3.0, 0.5e-3
    block = _sphere_block(n, chi, R)
    mask = lattice_sphere_chi(n, chi).transpose(2, 1, 0).ravel() > 0
    sb = fx.MagneticSystem(bodies=[block], applied_H=(0, 0, 1000.0)).solve("fft", tolerance=1e-12)
    c = sb.element_centers(block)[mask]
    cloud = fx.ElementSet(c, 2 * R / n, chi)
    se = fx.MagneticSystem(bodies=[cloud], applied_H=(0, 0, 1000.0)).solve("dense-lu")
    np.testing.assert_allclose(sb.magnetization(block)[mask], se.magnetization(cloud), rtol=0, atol=1e-8)


def test_lu_and_gmres_agree():
    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01, 0.01, 0.01), polarization=(0.1, 0, 1.0))
    iron = fx.SoftBlock(center=(0.002, 0, 0.013), size=(0.01, 0.006, 0.004), chi=999.0, cells=(8, 6, 4))
    cloud = fx.ElementSet(np.array([[0.02, 0.0, 0.0], [0.0205, 0.0004, 0.0]]), 0.001, 50.0)  # overlapping pair
    system = fx.MagneticSystem(sources=[magnet], bodies=[iron, cloud])
    lu = system.solve("dense-lu")
    m_lu = lu.magnetization().copy()
    assert system.solve("dense").report["method"] == "DenseLu"  # small: LU
    gm = system.solve("dense-gmres", tolerance=1e-12)
    ff = system.solve("fft", tolerance=1e-12)
    assert lu.report["method"] == "DenseLu" and gm.report["method"] == "DenseGmres" and ff.report["method"] == "Fft"
    assert gm.report["relative_residual"] < 1e-11 and ff.report["relative_residual"] < 1e-11
    # residual 1e-12 with condition ~chi: agreement ~1e-9 relative (measured 3.5e-12)
    for other in (gm, ff):
        np.testing.assert_allclose(other.magnetization(), m_lu, rtol=0, atol=1e-8 * np.abs(m_lu).max())
    # each solution is its own snapshot: the later solves left the first one's values as they
    # were, bit for bit (and the solves themselves differ in the last bits)
    assert np.array_equal(lu.magnetization(), m_lu)
    assert not np.array_equal(gm.magnetization(), m_lu)


def test_fft_operator_matches_dense_operator():
    # two lattice bodies of different cell shapes, spheres and cuboids in sets, a magnet
    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01, 0.01, 0.01), polarization=(0, 0.2, 1.0))
    a = fx.SoftBlock(center=(0.001, 0, 0.015), size=(0.01, 0.008, 0.006), chi=999.0, cells=(5, 4, 3))
    b = fx.SoftBlock(center=(-0.02, 0, 0.0), size=(0.003, 0.012, 0.002), chi=3.0, cells=(3, 7, 2))
    spheres = fx.ElementSet(np.array([[0.02, 0, 0], [0.021, 0.0004, 0], [0.02, 0.003, 0.001]]), 0.001, 50.0, shape="sphere")
    system = fx.MagneticSystem(sources=[magnet], bodies=[a, b, spheres])
    # round-off of the FFT convolution: mumax3 uses 1e-6 as its start-up tolerance; the
    # transform of this size is good to ~1e-15 (measured 5.6e-16)
    assert system.check_fast_operator() < 1e-12


def test_kelvin_force_matches_maxwell_stress():
    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01, 0.01, 0.01), polarization=(0, 0, 1.0))
    diffs = []
    for n in (4, 6):
        iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01, 0.01, 0.01), chi=999.0, cells=(n, n, n))
        sol = fx.MagneticSystem(sources=[magnet], bodies=[iron]).solve()
        Fk = sol.force(iron)
        Fm = maxwell_force(sol, np.array([-0.0075, -0.0075, 0.0075]), np.array([0.0075, 0.0075, 0.0225]))
        diffs.append(abs(Fk[2] / Fm[2] - 1))
        # lateral components vanish by symmetry
        assert abs(Fk[0]) < 1e-9 * abs(Fk[2]) and abs(Fk[1]) < 1e-9 * abs(Fk[2])
    # The centre-point Kelvin force against the stress integral of the same solution: measured
    # 3.0e-4 (n = 4) and 5.8e-5 (n = 6), observed order 4.05 here and 4.0-4.1 on to 16^3
    # (docs/validation.md), far above the surface quadrature's ~5e-6.
    assert diffs[0] < 5e-4 and diffs[1] < 1e-4
    order = math.log(diffs[0] / diffs[1]) / math.log(6 / 4)
    assert 3.5 < order < 4.5, order


def _mmr_soft_iron(n):
    magnet = magpy.magnet.Cuboid(polarization=(0, 0, 1.0), dimension=(0.01, 0.01, 0.01), position=(0, 0, 0))
    iron = magpy.magnet.Cuboid(polarization=(0, 0, 0), dimension=(0.01, 0.01, 0.01), position=(0, 0, 0.015))
    magnet.susceptibility = 0.0
    iron_mesh = mesh_Cuboid(iron, (n, n, n))
    iron_mesh.susceptibility = 999.0
    coll = magpy.Collection(magnet, iron_mesh)
    apply_demag(coll, inplace=True, solver="direct")
    return magnet, iron_mesh


def test_soft_iron_matches_magpylib_material_response():
    n = 6
    mag_ref, iron_ref = _mmr_soft_iron(n)
    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01, 0.01, 0.01), polarization=(0, 0, 1.0))
    iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01, 0.01, 0.01), chi=999.0, cells=(n, n, n))
    sol = fx.MagneticSystem(sources=[magnet], bodies=[iron]).solve()
    # cell polarizations, matched by centre
    ref_c = np.array([c.position for c in iron_ref.sources_all])
    ref_J = np.array([c.orientation.apply(c.polarization) for c in iron_ref.sources_all])
    ours_c = sol.element_centers(iron)
    order = [int(np.argmin(np.linalg.norm(ours_c - p, axis=1))) for p in ref_c]
    J = sol.polarization(iron)[order]
    # same equations, independent code: the peers agree with each other to 1e-7
    np.testing.assert_allclose(J, ref_J, rtol=0, atol=1e-7 * np.abs(ref_J).max())
    # B in the gap and beside the iron
    pts = np.array([[0, 0, 0.0075], [0.002, -0.003, 0.008], [0.008, 0, 0.015], [0, 0.009, 0.02], [0.001, 0.001, 0.026]])
    B_ref = magpy.getB([mag_ref, iron_ref], pts, sumup=True)
    np.testing.assert_allclose(sol.B(pts), B_ref, rtol=0, atol=1e-7 * np.abs(B_ref).max())
    # force on the iron: magpylib.getFT on the solved cells (each cell one dipole, finite
    # differences with eps 1e-5 of the system size) <> ferrox's analytic-gradient Kelvin force
    F_ref, _ = magpy.getFT(mag_ref, iron_ref, meshing=1, eps=1e-7)
    F = sol.force(iron)
    np.testing.assert_allclose(F, F_ref, rtol=0, atol=1e-5 * abs(F_ref[2]))


def test_soft_iron_force_converges_under_refinement():
    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01, 0.01, 0.01), polarization=(0, 0, 1.0))
    F = []
    for n in (4, 8, 12):
        iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01, 0.01, 0.01), chi=999.0, cells=(n, n, n))
        F.append(fx.MagneticSystem(sources=[magnet], bodies=[iron]).solve().force(iron)[2])
    # measured -1.1396 / -1.1676 / -1.1745 N: monotone, with the observed order p of
    # F(n) = F_inf + C n^-p from the three (solved from the ratio of the two differences) 1.54,
    # the order of a field singular at the cube's edges, not of a smooth one (2); F_inf -1.182 N
    assert F[0] < 0 and F[2] < F[1] < F[0]
    r = (F[0] - F[1]) / (F[1] - F[2])
    ratio = lambda p: (1 - 2**-p) / (2**-p - 3**-p)  # increasing in p
    lo, hi = 0.5, 3.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ratio(mid) < r else (lo, mid)
    assert 1.3 < lo < 1.8, lo


def test_torque_changes_with_pivot_as_r_cross_f():
    # torque about a new pivot = torque about the old one + (p_old - p_new) x F_total
    magnet = fx.CuboidMagnet(center=(0.003, 0, 0), size=(0.01, 0.01, 0.01), polarization=(0.3, 0, 1.0))
    iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.012, 0.006, 0.004), chi=100.0, cells=(6, 3, 2))
    sol = fx.MagneticSystem(sources=[magnet], bodies=[iron]).solve()
    f, t = sol.element_forces(iron, about=(0, 0, 0.015))
    f2, t2 = sol.element_forces(iron, about=(0.01, 0.0, 0.0))
    dp = np.array([0, 0, 0.015]) - np.array([0.01, 0.0, 0.0])
    np.testing.assert_allclose(t2.sum(0), t.sum(0) + np.cross(dp, f.sum(0)), rtol=1e-10, atol=1e-15)
    # the body's torque is its elements' sum (and not zero: the oblique magnet turns the bar)
    T = sol.torque(iron, about=(0, 0, 0.015))
    np.testing.assert_allclose(T, t.sum(0), rtol=1e-12, atol=1e-12 * np.abs(t).sum())
    assert np.linalg.norm(T) > 1e-3 * np.abs(t).sum()


def test_particles_on_a_lattice_use_the_fft_path():
    # particles at their initial lattice positions (a staircase droplet) are detected as a
    # lattice; after a random displacement they are not, and the dense blocks take over
    chi = lattice_sphere_chi(12, 0.5)
    h = 0.5e-3
    idx = np.argwhere(chi > 0)
    centers = (idx - 5.5) * h
    magnet = fx.CuboidMagnet(center=(0, 0, -0.019), size=(0.01,) * 3, polarization=(0, 0, 0.2))
    on = fx.ElementSet(centers, h, 0.5)
    sys_on = fx.MagneticSystem(sources=[magnet], bodies=[on])
    assert sys_on.check_fast_operator() < 1e-12
    a = sys_on.solve("fft", tolerance=1e-12)
    b = sys_on.solve("dense-lu")
    np.testing.assert_allclose(a.magnetization(), b.magnetization(), rtol=0, atol=1e-9 * np.abs(b.magnetization()).max())
    assert sys_on.solve().report["method"] == "Fft"  # auto picks the lattice path
    moved = fx.ElementSet(centers + np.random.default_rng(3).uniform(-0.1, 0.1, centers.shape) * h, h, 0.5)
    sys_off = fx.MagneticSystem(sources=[magnet], bodies=[moved])
    # off the lattice the set takes the precorrected FFT (its error is the interpolation's,
    # see test_precorrected_fft_matches_dense_off_lattice); auto stays dense at this size
    assert sys_off.n_elements >= 512
    assert sys_off.check_fast_operator(fx.PrecorrectedFFT.accurate()) < 1e-6
    assert sys_off.solve().report["method"] == "DenseGmres"


def _displaced_cloud(n, disp, seed=7):
    # cubes of a lattice of spacing h, each coordinate moved by up to disp * h
    h = 1e-3
    idx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return (idx + np.random.default_rng(seed).uniform(-disp, disp, idx.shape)) * h, h


def test_precorrected_fft_matches_dense_off_lattice():
    # issue 3's off-lattice target: particles displaced at random by up to 30 % of the
    # spacing, the fast solve within 1e-6 (max-norm, relative) of the dense LU solve, here
    # 1000 cubes (mu_r 1.5, the thesis's ferrofluid) in a uniform field
    centers, h = _displaced_cloud(10, 0.3)
    cloud = fx.ElementSet(centers, h, 0.5)
    system = fx.MagneticSystem(bodies=[cloud], applied_H=(3e4, 2e4, 1e5))
    m_lu = system.solve("dense-lu").magnetization()
    scale = np.abs(m_lu).max()
    errs = {}
    for name, p in (("default", fx.PrecorrectedFFT()), ("accurate", fx.PrecorrectedFFT.accurate())):
        sol = system.solve("fft", tolerance=1e-12, pfft=p)
        assert sol.report["method"] == "Fft"
        errs[name] = np.abs(sol.magnetization() - m_lu).max() / scale
    # measured 5.0e-4 (stencil 4, grid = element size, near 4 edges) and 2.5e-7 (stencil 6,
    # grid half the element size, near 5): the interpolation error falls as (g / r)^stencil
    assert errs["accurate"] < 1e-6
    assert errs["default"] < 1e-3
    assert errs["accurate"] < errs["default"] / 100
    # and the operator alone (one product with a random vector) behaves alike
    assert system.check_fast_operator(fx.PrecorrectedFFT.accurate()) < 1e-6


def test_precorrected_fft_error_falls_with_grid_spacing():
    # interpolation of degree s - 1 on a grid of spacing g: the far-field error falls as
    # g^s; halving g at stencil 4 must cut it by far more than half (measured 5.0e-4 ->
    # 2.7e-5 -> 6.4e-6 for refine 1, 2, 3 on 1000 cubes; a bound of 1/4 per halving leaves
    # room for the near field's share, which does not change with g)
    centers, h = _displaced_cloud(10, 0.3, seed=11)
    system = fx.MagneticSystem(bodies=[fx.ElementSet(centers, h, 0.5)], applied_H=(0, 0, 1e5))
    e = [system.check_fast_operator(fx.PrecorrectedFFT(stencil=4, refine=r, near=4.0)) for r in (1, 2)]
    assert e[1] < e[0] / 4


def test_precorrected_fft_options_are_validated():
    for bad in (dict(stencil=1), dict(stencil=9), dict(refine=0), dict(refine=5), dict(near=0.5), dict(near=float("nan"))):
        with pytest.raises(ValueError, match=next(iter(bad))):
            fx.PrecorrectedFFT(**bad)
    system = fx.MagneticSystem(bodies=[fx.ElementSet(np.zeros((1, 3)), 1e-3, 0.5)])
    with pytest.raises(ValueError, match="pfft"):
        system.solve("fft", pfft=(4, 1, 4.0))


def _soft_iron_system(n, chi=999.0):
    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01, 0.01, 0.01), polarization=(0, 0, 1.0))
    iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01, 0.01, 0.01), chi=chi, cells=(n, n, n))
    return fx.MagneticSystem(sources=[magnet], bodies=[iron])


def test_conjugate_gradients_match_lu_and_gmres():
    # the symmetric form (chi^-1 + N) M = H of one-size cells: CG, with block Jacobi or the
    # circulant + coarse preconditioner, reaches the LU solution; residual 1e-12 at chi 999
    # leaves ~1e-9 relative (condition ~chi), so 1e-8 of the largest M
    system = _soft_iron_system(8)
    m_lu = system.solve("dense-lu").magnetization()
    its = {}
    for pc in ("block-jacobi", "circulant"):
        sol = system.solve("fft", krylov="cg", preconditioner=pc, tolerance=1e-12)
        assert sol.report["krylov"] == "cg"
        assert sol.report["relative_residual"] < 1e-11
        np.testing.assert_allclose(sol.magnetization(), m_lu, rtol=0, atol=1e-8 * np.abs(m_lu).max())
        its[pc] = sol.report["iterations"]
    gm = system.solve("fft", krylov="gmres", tolerance=1e-12)
    assert gm.report["krylov"] == "gmres"
    # at chi 999 the circulant saves iterations (measured 8^3: 48 vs 90 to 1e-12)
    assert its["circulant"] < 0.8 * its["block-jacobi"], its


def test_cg_needs_one_cell_size_and_auto_falls_back_to_gmres():
    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01, 0.01, 0.01), polarization=(0, 0.2, 1.0))
    a = fx.SoftBlock(center=(0.001, 0, 0.015), size=(0.01, 0.008, 0.006), chi=99.0, cells=(10, 8, 6))
    b = fx.SoftBlock(center=(-0.02, 0, 0.0), size=(0.003, 0.012, 0.002), chi=3.0, cells=(3, 7, 2))
    system = fx.MagneticSystem(sources=[magnet], bodies=[a, b])
    with pytest.raises(ValueError, match="krylov"):
        system.solve("fft", krylov="cg")
    sol = system.solve("fft", tolerance=1e-10)
    assert sol.report["krylov"] == "gmres"
    m_lu = system.solve("dense-lu").magnetization()
    np.testing.assert_allclose(sol.magnetization(), m_lu, rtol=0, atol=1e-7 * np.abs(m_lu).max())
    with pytest.raises(ValueError, match="preconditioner"):
        system.solve("fft", preconditioner="ilu")
    with pytest.raises(ValueError, match="krylov"):
        system.solve("fft", krylov="bicgstab")


def _jittered_lattice(k, spacing, z0, jitter, seed):
    g = (np.arange(k) - (k - 1) / 2) * spacing
    c = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + (0, 0, z0)
    return c + np.random.default_rng(seed).uniform(-jitter, jitter, c.shape)


def test_iteration_counts_stay_flat_for_particles_at_chi_999():
    # issue 3's flat count for particles (iron bodies: test_potential_form.py). Steel balls:
    # 0.98 mm spheres on a jittered 1 mm lattice at chi 999 (dense GMRES, block Jacobi):
    # measured 18 iterations for 216, 512, 1728 and 4096 balls. Separated cubes off any
    # lattice (0.7 of the spacing, moved by up to 0.15 of it; precorrected FFT + CG): 16-17
    # from 512 to 8000. Each pair of sizes here must agree within 2 iterations and stay <= 20.
    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01,) * 3, polarization=(0, 0, 1.0))
    counts = []
    for k in (6, 12):
        c = _jittered_lattice(k, 1e-3, 0.006 + k * 0.5e-3, 0.02e-3, 1)
        balls = fx.ElementSet(centers=c, sizes=np.full(len(c), 0.98e-3), chi=999.0, shape="sphere")
        counts.append(fx.MagneticSystem([magnet], [balls]).solve("dense-gmres", tolerance=1e-8).report["iterations"])
    assert abs(counts[1] - counts[0]) <= 2 and max(counts) <= 20, counts
    counts = []
    for n in (8, 16):
        h = 0.01 / n
        c = _jittered_lattice(n, h, 0.015, 0.15 * h, 2)
        cubes = fx.ElementSet(centers=c, sizes=np.full(len(c), 0.7 * h), chi=999.0)
        sol = fx.MagneticSystem([magnet], [cubes]).solve("fft", tolerance=1e-8)
        counts.append(sol.report["iterations"])
    assert abs(counts[1] - counts[0]) <= 2 and max(counts) <= 20, counts
