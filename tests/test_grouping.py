"""Grouping (thesis Sec. 2.2.4) and the accuracy metric D_M (eq. 2.65), cross-checked
against the ungrouped solve of the same particles:

- D_M: 0 for identical fields, invariant to scale, 1 for uncorrelated ones;
- a droplet of lattice particles: D_M(grouped, ungrouped) small, interior much smaller than
  surface (the staircase surface's cell-scale variation is what a voxel fit cannot hold);
- partly filled voxels (an element on the particles' bounding box, with its fill fraction):
  the total moment of a slab whose top voxel layer is half full stays within 1% of the
  ungrouped moment;
- dropped voxels: particles there still get a finite, sensible magnetization.
"""

import numpy as np
import pytest

import ferrox as fx
from ferrox.validation.reference import lattice_sphere_chi


def test_d_m_basic_properties(rng):
    a = rng.normal(size=(100, 3))
    assert fx.d_m(a, a) == pytest.approx(0.0, abs=1e-15)
    assert fx.d_m(a, 3.0 * a + 1.0) == pytest.approx(0.0, abs=1e-14)  # Pearson: affine-invariant
    assert fx.d_m(a, -a) == pytest.approx(2.0)
    b = rng.normal(size=(100000, 3))
    c = rng.normal(size=(100000, 3))
    # flattened, 3 x 10^5 independent samples: the sample correlation's standard deviation is
    # 1 / sqrt(3e5) = 0.0018, so 0.02 is 11 sigma (a check of the normalization, not of luck)
    assert abs(fx.d_m(b, c) - 1.0) < 0.02
    with pytest.raises(ValueError):
        fx.d_m(a, a[:10])


def _droplet(n=16, h=0.5e-3):
    idx = np.argwhere(lattice_sphere_chi(n, 1.0) > 0)
    return (idx - (n - 1) / 2) * h


def test_grouped_droplet_against_ungrouped():
    centers = _droplet()
    magnet = fx.CuboidMagnet(center=(0, 0, -0.017), size=(0.01,) * 3, coercivity=159155.0, direction=(0, 0, 1))
    drop = fx.ElementSet(centers, 0.5e-3, 0.5)
    system = fx.MagneticSystem(sources=[magnet], bodies=[drop])
    ref = system.solve("fft", tolerance=1e-12)
    g = system.solve("grouped", voxel=1e-3)
    # a 16-particle-wide droplet in 1 mm voxels: at most the 8^3 bounding voxels, at least
    # the 4^3 interior ones
    assert 64 < g.report["voxels"] < 512
    assert g.report["dropped_voxels"] == 0 and g.report["constant_voxels"] == 0
    Mr, Mg = ref.magnetization(drop), g.magnetization(drop)
    dm = fx.d_m(Mr, Mg)
    r = np.linalg.norm(centers, axis=1)
    inner = r < 0.6 * r.max()
    dm_inner = fx.d_m(Mr[inner], Mg[inner])
    # measured 1.5e-3 overall and 1.6e-5 inside (docs/validation.md): the surface cells of a
    # staircase droplet vary cell by cell (|M| spread 40%) and a voxel fit smooths that out
    assert dm < 3e-3
    assert dm_inner < 1e-4
    assert dm_inner < dm / 10
    # the field outside changes little: B 2 mm above the droplet within 1%
    p = np.array([[0, 0, r.max() + 2e-3], [0.003, 0, r.max() + 2e-3]])
    np.testing.assert_allclose(g.B(p), ref.B(p), rtol=0, atol=1e-2 * np.abs(ref.B(p)).max())


def test_partly_filled_voxels_keep_the_moment():
    # a slab 4 x 4 voxels wide and 1.5 voxels thick: the top voxel layer is half full
    h = 0.5e-3
    ii, jj, kk = np.meshgrid(np.arange(8), np.arange(8), np.arange(3), indexing="ij")
    centers = (np.column_stack([ii.ravel(), jj.ravel(), kk.ravel()]) + 0.5) * h
    slab = fx.ElementSet(centers, h, 0.5)
    system = fx.MagneticSystem(bodies=[slab], applied_H=(0, 0, 1000.0))
    ref = system.solve("dense-lu")
    g = system.solve("grouped", voxel=1e-3)
    assert g.report["voxels"] == 4 * 4 * 2
    moment_ref = ref.magnetization(slab).sum(0)[2]
    moment_g = g.magnetization(slab).sum(0)[2]
    # bounding-box rule: measured -0.36% when written (2026-12-12), +0.94% on 2026-12-18 (the
    # interpolation's later fallbacks and snapping; the tolerance is unchanged). A voxel-sized
    # element with a halved susceptibility (plain volume fraction) gave +5.5% here: it spreads
    # the top layer's material over the whole voxel, and in a normal field its material
    # magnetization rises by (1 + chi)/(1 + chi/2) = 1.2. The bound, 1 %, is what the rule is
    # for: under a fifth of that alternative's error. It is a model's error, not a convergence,
    # and now sits at 94 % of the bound: a change that moves it further fails here on purpose.
    assert moment_g == pytest.approx(moment_ref, rel=1e-2)


def test_partial_cell_product_matches_dense_blocks():
    # a layer 16 mm across and 2.5 mm deep of 0.5 mm particles in 1 mm voxels, as the dome's:
    # the top voxel layer half full, the round rim cut. The partly filled voxels' product by
    # the partial-cell FFT (default PartialCells) against dense blocks, both solved to 1e-12:
    # the magnetizations within 1e-6 (the operator's measured error is 5e-7, the solve's
    # response to it smaller), and not bit-identical (the fast path ran)
    h = 0.5e-3
    ii, jj, kk = np.meshgrid(np.arange(32), np.arange(32), np.arange(5), indexing="ij")
    c = (np.column_stack([ii.ravel(), jj.ravel(), kk.ravel()]) + 0.5) * h
    c[:, :2] -= 8e-3
    c = c[np.hypot(c[:, 0], c[:, 1]) < 8e-3]
    layer = fx.ElementSet(c, h, 0.5)
    magnet = fx.CuboidMagnet(center=(0, 0, -0.008), size=(0.01,) * 3, coercivity=159155.0, direction=(0, 0, 1))
    system = fx.MagneticSystem(sources=[magnet], bodies=[layer])
    fast = system.solve("grouped", voxel=1e-3, inner="fft", tolerance=1e-12)
    dense = system.solve("grouped", voxel=1e-3, inner="fft", tolerance=1e-12, partial_cells=None)
    assert fast.report["voxels"] > 500
    a, b = fast.magnetization(layer), dense.magnetization(layer)
    err = np.abs(a - b).max() / np.abs(b).max()
    assert 0 < err < 1e-6, err
    with pytest.raises(ValueError, match="stencil"):
        fx.PartialCells(stencil=4)
    with pytest.raises(ValueError, match="near"):
        fx.PartialCells(near=1.0)
    with pytest.raises(ValueError, match="stencil - 1"):
        fx.PartialCells(stencil=9, near=6.0)
    with pytest.raises(ValueError, match="partial_cells"):
        system.solve("grouped", voxel=1e-3, partial_cells=(7, 8.0))


def test_dropped_voxels_give_finite_magnetizations():
    h = 0.5e-3
    dense = (np.argwhere(np.ones((4, 4, 4))) + 0.5) * h
    stray = np.array([[5.25e-3, 0.25e-3, 0.25e-3]])  # alone in its voxel, far from the rest
    cloud = fx.ElementSet(np.vstack([dense, stray]), h, 2.0)
    system = fx.MagneticSystem(bodies=[cloud], applied_H=(0, 0, 1000.0))
    g = system.solve("grouped", voxel=1e-3, min_particles=2)
    assert g.report["dropped_voxels"] == 1 and g.report["particles_in_dropped_voxels"] == 1
    m = g.magnetization(cloud)
    assert np.all(np.isfinite(m))
    # the stray particle, with no kept neighbour, is a lone cube in the applied field
    assert m[-1, 2] == pytest.approx(2.0 * 1000.0 / (1 + 2.0 / 3), rel=1e-12)


def test_grouping_arguments():
    cloud = fx.ElementSet(np.zeros((1, 3)), 1e-3, 1.0)
    system = fx.MagneticSystem(bodies=[cloud], applied_H=(0, 0, 1.0))
    with pytest.raises(ValueError, match="voxel"):
        system.solve("grouped")
    with pytest.raises(ValueError, match="voxel"):
        system.solve("grouped", voxel=-1.0)
    with pytest.raises(ValueError, match="min_particles"):
        system.solve("grouped", voxel=1e-3, min_particles=0)
    with pytest.raises(ValueError, match="only used by method 'grouped'"):
        system.solve("auto", voxel=1e-3)
    block = fx.SoftBlock(center=(0, 0, 0.01), size=(1e-3,) * 3, chi=1.0, cells=(2, 2, 2))
    with pytest.raises(ValueError, match="particle sets"):
        fx.MagneticSystem(bodies=[block], applied_H=(0, 0, 1.0)).solve("grouped", voxel=1e-3)
    with pytest.raises(ValueError, match="grouping"):
        system.solve("grouped", voxel=1e-3, grouping="cic")
    with pytest.raises(ValueError, match="only used by method 'grouped'"):
        system.solve("auto", grouping="smooth")
    # smooth grouping solves particle sets only: a SoftBlock beside them is refused by name
    with pytest.raises(ValueError, match="particle sets"):
        fx.MagneticSystem(bodies=[cloud, block], applied_H=(0, 0, 1.0)).solve("grouped", voxel=1e-3, grouping="smooth")


def test_smooth_grouping_of_a_lone_cube_in_a_uniform_field():
    # a single cube at a voxel centre is spread onto that voxel alone (fill (d / voxel)^3
    # = 1 for d = voxel) and is then the exact lone cube: M = chi H / (1 + chi / 3)
    cloud = fx.ElementSet(np.array([[0.5e-3, 0.5e-3, 0.5e-3]]), 1e-3, 2.0)
    system = fx.MagneticSystem(bodies=[cloud], applied_H=(0, 0, 1000.0))
    g = system.solve("grouped", voxel=1e-3, grouping="smooth", tolerance=1e-12)
    assert g.magnetization()[0, 2] == pytest.approx(2.0 * 1000.0 / (1 + 2.0 / 3), rel=1e-10)
    assert g.report["voxels"] == 1


@pytest.mark.parametrize("layers, offset", [(3, 0.0), (3, 0.25e-3), (4, 0.25e-3), (5, 0.0)])
def test_smooth_grouping_keeps_the_moment_of_a_thin_slab(layers, offset):
    # 4 x 4 mm slabs of 3-5 particle layers, shifted by half a particle: the smooth fill
    # spreads the surfaces over a voxel, the laminate susceptibility across them keeps the
    # moment in a normal field, the diluted one along them. Measured against dense LU
    # (2026-12-18): at most 1.75 % off (3 layers, normal field), binning 0.0-1.2 %
    h = 0.5e-3
    ii, jj, kk = np.meshgrid(np.arange(8), np.arange(8), np.arange(layers), indexing="ij")
    centers = (np.column_stack([ii.ravel(), jj.ravel(), kk.ravel()]) + 0.5) * h
    centers[:, 2] += offset
    for field, d in (((0, 0, 1000.0), 2), ((1000.0, 0, 0), 0)):
        system = fx.MagneticSystem(bodies=[fx.ElementSet(centers, h, 0.5)], applied_H=field)
        ref = system.solve("dense-lu").magnetization().sum(0)[d]
        g = system.solve("grouped", voxel=1e-3, grouping="smooth").magnetization().sum(0)[d]
        assert g == pytest.approx(ref, rel=2.5e-2)


def test_grouped_sphere_packing_at_high_chi_matches_the_ungrouped_solve():
    # 8^3 steel-like balls (chi 999, 0.98 mm on a 1 mm lattice, jittered by up to 0.02 mm)
    # above the 1 T cube magnet, 2 x 2 x 2 balls per 2 mm voxel: the grouped mean M_z against
    # the ungrouped dense solve of the 512 spheres (the reference: the thesis's own
    # one-sphere-one-element model). Measured 315.1 against 315.8 kA/m with the voxels'
    # Maxwell-Garnett susceptibility; the plain fill-fraction rule phi * chi gave 679.9 (2.2x).
    # Tolerance 2 %: an effective medium at fill 0.49 on a cubic lattice of spheres is not
    # exact (Rayleigh's higher multipoles), and the 26-neighbour fit over 4^3 voxels is coarse.
    rng = np.random.default_rng(1)
    g = (np.arange(8) - 3.5) * 1.0e-3
    c = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + (0, 0, 0.010)
    c += rng.uniform(-0.02e-3, 0.02e-3, c.shape)
    balls = fx.ElementSet(centers=c, sizes=np.full(len(c), 0.98e-3), chi=999.0, shape="sphere")
    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01,) * 3, polarization=(0, 0, 1.0))
    system = fx.MagneticSystem([magnet], [balls])
    ref = system.solve("dense", tolerance=1e-10).magnetization()[:, 2].mean()
    grouped = system.solve("grouped", voxel=2e-3, tolerance=1e-10).magnetization()[:, 2].mean()
    assert abs(grouped / ref - 1) < 0.02, (grouped, ref)
