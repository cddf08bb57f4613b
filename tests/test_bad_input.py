"""Bad input is refused before work starts, with a message naming the argument; special
points give documented finite values, never NaN."""

import numpy as np
import pytest

import ferrox as fx

MAG = dict(center=(0, 0, 0), size=(0.01, 0.01, 0.01), polarization=(0, 0, 1.0))


@pytest.mark.parametrize("kw, field", [
    (dict(size=(0.0, 0.01, 0.01)), "size"),
    (dict(size=(-0.01, 0.01, 0.01)), "size"),
    (dict(size=(np.nan, 0.01, 0.01)), "size"),
    (dict(center=(0, np.inf, 0)), "center"),
    (dict(polarization=(0, np.nan, 1)), "polarization"),
    (dict(size=(0.01, 0.01)), "size"),
])
def test_magnet_arguments(kw, field):
    with pytest.raises(ValueError, match=field):
        fx.CuboidMagnet(**{**MAG, **kw})


def test_magnet_strength_given_once():
    with pytest.raises(ValueError, match="exactly one"):
        fx.CuboidMagnet(center=(0, 0, 0), size=(1, 1, 1), polarization=(0, 0, 1), remanence=1.0, direction=(0, 0, 1))
    with pytest.raises(ValueError, match="direction"):
        fx.CuboidMagnet(center=(0, 0, 0), size=(1, 1, 1), remanence=1.0)
    m = fx.CuboidMagnet(center=(0, 0, 0), size=(1, 1, 1), coercivity=795775.0, direction=(0, 2, 0))
    # thesis convention: 795775 A/m <-> 1 T
    np.testing.assert_allclose(m.polarization, [0, 1.0, 0], rtol=1e-6)


def test_rotation_must_be_proper():
    with pytest.raises(ValueError, match="rotation"):
        fx.CuboidMagnet(**MAG, rotation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="rotation"):
        fx.BoxConductor(center=(0, 0, 0), size=(1, 1, 1), current_density=(0, 0, 1), rotation=2 * np.eye(3))


@pytest.mark.parametrize("kw, field", [
    (dict(chi=-1.0), "chi"),
    (dict(chi=-2.0), "chi"),
    (dict(chi=np.nan), "chi"),
    (dict(cells=(0, 1, 1)), "cells"),
    (dict(cells=(2, 2)), "cells"),
    (dict(size=(0.01, 0, 0.01)), "size"),
])
def test_block_arguments(kw, field):
    args = dict(center=(0, 0, 0.02), size=(0.01, 0.01, 0.01), chi=10.0, cells=(2, 2, 2))
    with pytest.raises(ValueError, match=field):
        fx.SoftBlock(**{**args, **kw})


def test_element_set_arguments():
    c = np.zeros((3, 3))
    with pytest.raises(ValueError, match="sizes"):
        fx.ElementSet(c, np.ones((2, 3)), 1.0)
    with pytest.raises(ValueError, match="chi"):
        fx.ElementSet(c, 1.0, np.ones(4))
    with pytest.raises(ValueError, match="centers"):
        fx.ElementSet(np.zeros((0, 3)), 1.0, 1.0)
    with pytest.raises(ValueError, match="shape"):
        fx.ElementSet(c, 1.0, 1.0, shape="cylinder")
    with pytest.raises(ValueError, match=r"chi\[1\]"):
        fx.MagneticSystem(bodies=[fx.ElementSet(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), 0.5, [1.0, -1.5, 1.0])])
    with pytest.raises(ValueError, match=r"sizes\[0\]"):
        fx.MagneticSystem(bodies=[fx.ElementSet(np.array([[0, 0, 0.0]]), -1.0, 1.0)])
    with pytest.raises(ValueError, match=r"centers\[0\]"):
        fx.MagneticSystem(bodies=[fx.ElementSet(np.array([[0, np.nan, 0.0]]), 1.0, 1.0)])


def test_empty_system():
    with pytest.raises(ValueError, match="no sources and no bodies"):
        fx.MagneticSystem()


def test_body_overlapping_magnet_is_refused():
    magnet = fx.CuboidMagnet(**MAG)
    iron = fx.SoftBlock(center=(0, 0, 0.009), size=(0.01, 0.01, 0.01), chi=999.0, cells=(2, 2, 2))
    with pytest.raises(ValueError, match="overlap"):
        fx.MagneticSystem(sources=[magnet], bodies=[iron])
    # touching is allowed (the thesis's check case rests the iron on the magnet)
    touching = fx.SoftBlock(center=(0, 0, 0.01), size=(0.01, 0.01, 0.01), chi=999.0, cells=(2, 2, 2))
    fx.MagneticSystem(sources=[magnet], bodies=[touching]).solve()


def test_body_overlapping_rotated_magnet_is_refused():
    rot = np.array([[np.cos(0.5), -np.sin(0.5), 0], [np.sin(0.5), np.cos(0.5), 0], [0, 0, 1.0]])
    magnet = fx.CuboidMagnet(**MAG, rotation=rot)
    # inside the rotated magnet's bounding box but clear of the magnet itself
    clear = fx.ElementSet(np.array([[0.0068, 0.0068, 0.0]]), 0.0005, 10.0)
    fx.MagneticSystem(sources=[magnet], bodies=[clear])
    hit = fx.ElementSet(np.array([[0.004, 0.0, 0.0]]), 0.0005, 10.0)
    with pytest.raises(ValueError, match="overlap"):
        fx.MagneticSystem(sources=[magnet], bodies=[hit])


def test_bodies_overlapping_each_other_are_refused():
    a = fx.SoftBlock(center=(0, 0, 0.02), size=(0.01, 0.01, 0.01), chi=10.0, cells=(2, 2, 2), name="a")
    b = fx.ElementSet(np.array([[0.004, 0.004, 0.024]]), 0.002, 5.0, name="b")
    with pytest.raises(ValueError, match="overlap bodies"):
        fx.MagneticSystem(bodies=[a, b], applied_H=(0, 0, 1))


def test_overlapping_elements_within_a_set_stay_finite():
    # particles that moved into each other: documented as allowed, finite result
    c = np.array([[0, 0, 0], [0.0003, 0, 0], [0.0005, 0.0005, 0.0005]])
    cloud = fx.ElementSet(c, 0.001, 999.0)
    sol = fx.MagneticSystem(bodies=[cloud], applied_H=(0, 0, 1000.0)).solve()
    assert np.all(np.isfinite(sol.magnetization(cloud)))
    spheres = fx.ElementSet(c, 0.001, 999.0, shape="sphere")
    sol = fx.MagneticSystem(bodies=[spheres], applied_H=(0, 0, 1000.0)).solve()
    assert np.all(np.isfinite(sol.magnetization(spheres)))


def test_points_on_edges_and_corners_are_finite():
    magnet = fx.CuboidMagnet(**MAG)
    sol = fx.MagneticSystem(sources=[magnet]).solve()
    pts = np.array([[0.005, 0.005, 0.005], [0.005, 0.005, 0.0], [0.005, 0, 0], [0, 0, 0.005],
                    [0.005, 0.005, 0.02], [0.005, 0.005, -0.02]])
    for f in (sol.B, sol.H):
        assert np.all(np.isfinite(f(pts)))
    assert np.all(np.isfinite(sol.gradient(pts)))
    # on a pole face: B_z is the mean of the inside and outside limits (both equal: B_n is
    # continuous), H_z is the mean of its two one-sided values
    e = 1e-10
    up, dn = sol.H([0, 0, 0.005 + e]), sol.H([0, 0, 0.005 - e])
    # (atol: rounding of the corner sums, ~1e-16 of the 8e5 A/m scale)
    np.testing.assert_allclose(sol.H([0, 0, 0.005]), 0.5 * (up + dn), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(sol.B([0, 0, 0.005])[2], sol.B([0, 0, 0.005 + e])[2], rtol=1e-6)


def test_bad_points_and_methods():
    sol = fx.MagneticSystem(sources=[fx.CuboidMagnet(**MAG)]).solve()
    with pytest.raises(ValueError, match="points"):
        sol.B(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"points\[1\]"):
        sol.B(np.array([[0, 0, 1.0], [np.nan, 0, 0]]))
    sys = fx.MagneticSystem(sources=[fx.CuboidMagnet(**MAG)],
                            bodies=[fx.SoftBlock(center=(0, 0, 0.02), size=(0.01,) * 3, chi=5.0)])
    with pytest.raises(ValueError, match="method"):
        sys.solve("magic")
    with pytest.raises(ValueError, match="tolerance"):
        sys.solve("dense-gmres", tolerance=0.0)
    # counts are whole numbers >= 1, named (not an OverflowError from the binding)
    for kw, field in ((dict(restart=-5), "restart"), (dict(max_iterations=-1), "max_iterations"),
                      (dict(restart=2.5), "restart"), (dict(max_iterations=True), "max_iterations")):
        with pytest.raises(ValueError, match=field):
            sys.solve("dense-gmres", **kw)
    with pytest.raises(ValueError, match="inner"):
        fx.MagneticSystem(bodies=[fx.ElementSet(np.zeros((1, 3)), 1e-3, 1.0)], applied_H=(0, 0, 1.0)).solve(
            "grouped", voxel=5e-3, inner="bogus")


def test_dem_arguments_are_named():
    X = np.array([[0, 0, 0.001], [0, 0, 0.003]])
    with pytest.raises(ValueError, match="fixed_translation"):
        fx.Spheres(X, 0.5e-3, 7800.0, fixed_translation="no")  # np.asarray("no", bool) is True
    with pytest.raises(ValueError, match="radii"):
        fx.Spheres(X, "big", 7800.0)
    with pytest.raises(ValueError, match="material"):
        fx.Spheres(X, 0.5e-3, 7800.0, material=1.5)
    sp = fx.Spheres(X, 0.5e-3, 7800.0, fixed_translation=[True, False])
    assert sp.fixed_translation.tolist() == [True, False]
    sim = fx.DEMSimulation(sp, fx.LinearSpringDashpot(800.0, 0.6, 0.5), walls=[fx.PlaneWall((0, 0, 0), (0, 0, 1))], dt=1e-6)
    with pytest.raises(ValueError, match="steps"):
        sim.run(1.5)
    with pytest.raises(ValueError, match="wall"):
        sim.wall_force(99)
    with pytest.raises(ValueError, match="wall"):
        sim.compress(5, speed=0.01, until_force=1.0, max_steps=10)
    with pytest.raises(ValueError, match="bounds"):
        fx.DEMSimulation(sp, fx.LinearSpringDashpot(800.0, 0.6, 0.5), dt=1e-6, bounds=((0, 0, 0), (1, -1, 1)))
    for kw, field in ((dict(chi=-5.0), "chi"), (dict(chi="abc"), "chi"), (dict(chi=np.nan), "chi"),
                      (dict(polarization=(0.5, np.nan, 0)), "polarization")):
        with pytest.raises(ValueError, match=field):
            fx.PowderMagnetics(applied_B=(0, 0, 0.1), **kw)


def test_solver_that_cannot_converge_says_so():
    iron = fx.SoftBlock(center=(0, 0, 0), size=(0.01,) * 3, chi=999.0, cells=(6, 6, 6))
    sys = fx.MagneticSystem(bodies=[iron], applied_H=(0, 0, 1000.0))
    with pytest.raises(fx.SolverError, match="did not converge"):
        sys.solve("dense-gmres", tolerance=1e-12, restart=2, max_iterations=3)


def test_body_from_another_system():
    a = fx.SoftBlock(center=(0, 0, 0), size=(0.01,) * 3, chi=5.0)
    other = fx.SoftBlock(center=(0, 0, 0), size=(0.01,) * 3, chi=5.0)
    sol = fx.MagneticSystem(bodies=[a], applied_H=(0, 0, 1.0)).solve()
    with pytest.raises(ValueError, match="not part of this system"):
        sol.force(other)


def test_dense_solve_too_large_for_memory_is_refused_up_front():
    # 150k particles off any lattice: a dense matrix of 1.6 TB. Refused with a clear error
    # (no allocation, no abort); the message points to the lattice path.
    i = np.arange(150_000)
    # a row, about 1 m apart and off any lattice (a lattice would take the FFT path)
    centers = np.column_stack([i + 0.3 * np.sin(i), np.zeros_like(i), np.zeros_like(i)]).astype(float)
    cloud = fx.ElementSet(centers, 0.5, 10.0)
    sys = fx.MagneticSystem(bodies=[cloud], applied_H=(0, 0, 1.0))
    with pytest.raises(ValueError, match="GB"):
        sys.solve()
