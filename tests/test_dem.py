"""DEM through the Python API: analytic references (restitution, contact time, free fall),
bed preparation, determinism, bad input and instability handling."""

import math

import numpy as np
import pytest

import ferrox as fx

R = 0.25e-3
RHO = 7780.0
MASS = RHO * 4 / 3 * math.pi * R**3


def contact(e=0.6, mu=0.8):
    return fx.LinearSpringDashpot(k=800.0, restitution=e, friction=mu)


def test_head_on_restitution_and_contact_time_through_python():
    c = contact(0.6)
    tc = c.contact_time(MASS / 2)
    dt = tc / 60
    v0 = 0.2
    sp = fx.Spheres([[-R - 1e-6, 0, 0], [R + 1e-6, 0, 0]], R, RHO, velocities=[[v0, 0, 0], [-v0, 0, 0]])
    sim = fx.DEMSimulation(sp, c, gravity=(0, 0, 0), dt=dt)
    sim.run(int(4 * tc / dt))
    v = sim.velocities
    e = (v[1, 0] - v[0, 0]) / (2 * v0)
    # 1 %: the bound; at 60 steps per contact the integrator is within 0.2 %
    assert e == pytest.approx(0.6, rel=0.01)
    # momentum is conserved exactly (pair forces are antisymmetric to the bit)
    assert abs(v[0, 0] + v[1, 0]) < 1e-15
    # analytic contact time of the linear spring-dashpot: pi / (omega0 sqrt(1 - zeta^2))
    z = c.damping_ratio
    assert tc == pytest.approx(math.pi / (math.sqrt(800.0 / (MASS / 2)) * math.sqrt(1 - z * z)), rel=1e-14)


def test_free_fall_is_exact_and_floor_holds_a_ball_at_rest():
    sp = fx.Spheres([[0, 0, 5e-3]], R, RHO)
    c = contact()
    sim = fx.DEMSimulation(sp, c, walls=[fx.PlaneWall((0, 0, 0), (0, 0, 1))], dt=2e-6)
    sim.run(10000)  # 20 ms of free fall (velocity Verlet is exact for constant force)
    t = sim.time
    assert sim.positions[0, 2] == pytest.approx(5e-3 - 0.5 * 9.81 * t * t, abs=1e-12)
    sim.run(200000)  # 0.4 s more: bounces die out, the ball rests at its static overlap
    assert sim.positions[0, 2] == pytest.approx(R - MASS * 9.81 / 800.0, rel=1e-6)
    assert sim.wall_force(0)[2] == pytest.approx(-MASS * 9.81, rel=1e-6)


def test_random_bed_has_no_overlap_and_is_deterministic():
    a = fx.random_bed(500, R, "cylinder", (0, 0, 3e-3, 0, 10e-3), seed=3)
    b = fx.random_bed(500, R, "cylinder", (0, 0, 3e-3, 0, 10e-3), seed=3)
    assert np.array_equal(a, b)
    d = np.linalg.norm(a[:, None] - a[None], axis=2) + np.eye(500)
    assert d.min() >= 2 * R
    assert np.all(np.hypot(a[:, 0], a[:, 1]) <= 3e-3 - R)
    assert np.all((a[:, 2] >= R) & (a[:, 2] <= 10e-3 - R))
    with pytest.raises(ValueError, match="no room"):
        fx.random_bed(5000, R, "box", ((0, 0, 0), (2e-3, 2e-3, 2e-3)), max_attempts=200)


def test_settle_then_compress_a_bed():
    X = fx.random_bed(300, R, "box", ((0, 0, 0), (3e-3, 3e-3, 12e-3)), seed=1)
    sp = fx.Spheres(X, R, RHO)
    c = contact(0.6, 0.5)
    lid = fx.PlaneWall((0, 0, 12e-3), (0, 0, -1))
    sim = fx.DEMSimulation(sp, c, walls=[fx.BoxWall((0, 0, 0), (3e-3, 3e-3, 20e-3)), lid], dt=4e-6)
    steps = sim.settle(max_steps=100_000, kinetic_energy_per_particle=1e-13)
    assert steps < 100_000
    # the settled bed carries its weight on the box (1 %: "settled" is a kinetic energy of
    # 1e-13 J per ball, i.e. residual rattling at ~0.6 mm/s, measured 0.1 % here)
    weight = 300 * MASS * 9.81
    assert -sim.wall_force(0)[2] == pytest.approx(weight, rel=1e-2)
    z_top = sim.positions[:, 2].max()
    # lower the lid onto the bed until it pushes with 10x the bed's weight
    sim.compress(1, speed=0.05, until_force=10 * weight, max_steps=200_000)
    assert sim.wall_force(1)[2] >= 10 * weight  # the bed pushes the lid up
    assert sim.positions[:, 2].max() < z_top
    assert sim.step > steps


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="restitution"):
        fx.LinearSpringDashpot(k=800.0, restitution=1.5, friction=0.1)
    with pytest.raises(ValueError, match="k = -1"):
        fx.LinearSpringDashpot(k=-1, restitution=0.5, friction=0.1)
    with pytest.raises(ValueError, match=r"radii\[1\]"):
        fx.Spheres([[0, 0, 0], [1, 0, 0]], [1e-3, -1e-3], RHO)
    with pytest.raises(ValueError, match="dt"):
        fx.DEMSimulation(fx.Spheres([[0, 0, 0]], R, RHO), contact(), dt=0.0)
    with pytest.raises(ValueError, match="normal"):
        fx.DEMSimulation(fx.Spheres([[0, 0, 0]], R, RHO), contact(), walls=[fx.PlaneWall((0, 0, 0), (0, 0, 0))], dt=1e-6)
    with pytest.raises(ValueError, match="material pair"):
        fx.DEMSimulation(fx.Spheres([[0, 0, 0], [1e-3, 0, 0]], R, RHO, material=[0, 1]), {(0, 0): contact()}, dt=1e-6)


def test_large_dt_warns():
    with pytest.warns(fx.TimestepWarning, match="steps"):
        fx.DEMSimulation(fx.Spheres([[0, 0, 0]], R, RHO), contact(), dt=2e-5)


def test_instability_stops_with_last_good_state():
    # a ball shot through the floor at an absurd dt: the run stops and the state is the last
    # checked one (finite)
    sp = fx.Spheres([[0, 0, 1e-3]], R, RHO, velocities=[[0, 0, -50.0]])
    with pytest.warns(fx.TimestepWarning):
        sim = fx.DEMSimulation(sp, contact(), walls=[fx.PlaneWall((0, 0, 0), (0, 0, 1))], dt=1e-5,
                               bounds=((-1, -1, -1e-3), (1, 1, 1)))
    with pytest.raises(fx.SolverError, match="put back to step"):
        sim.run(1000, check_every=1)
    assert np.all(np.isfinite(sim.positions))
    assert sim.positions[0, 2] > -1e-3
