"""WLSM fluid through the Python API: hydrostatics, Laplace pressure, checkpoints, bad input,
a clean stop on instability. (Operator orders and exactness: crates/ferrox-fluid tests.)"""

import numpy as np
import pytest

import ferrox as fx

H = 0.01
LO, HI = (0.0, 0.0, 0.0), (0.06, 0.06, 0.12)


def tank(top=HI[2], **kw):
    x = fx.fluid_block(LO, HI, H)
    w = fx.box_walls(LO, HI, H, layers=3, top=top)
    return x, fx.FluidSimulation(x, w, spacing=H, dt=2e-3, **kw)


def test_hydrostatic_tank_pressure_and_rest():
    # lattice at rest: rho g depth (below the free surface, half a spacing above the top layer)
    # to round-off, no spurious velocity: the wall rows, the split divergence and the surface
    # condition make hydrostatics exact on a lattice (Rust test of the same at 0.5 s)
    x, sim = tank()
    sim.run(until=0.2)
    zs = x[:, 2].max() + H / 2
    exact = 1000.0 * 9.81 * (zs - sim.positions[:, 2])
    assert np.abs(sim.pressure - exact).max() < 1e-6 * 1000.0 * 9.81 * zs
    assert np.abs(sim.velocities).max() < 1e-9
    rep = sim.last_report()
    assert rep["surface"] == 36  # the top layer, 6 x 6
    assert rep["no_derivatives"] == 0


def test_hydrostatic_tank_with_walls_above_the_surface():
    # walls rising two spacings above the fluid tilt the surface normal at the wall (the
    # normal counts walls as filled space), and with it where the surface condition sits:
    # no longer exact, but within the 1 % of rho g depth after 1 s; spurious motion
    # (a slow slosh at the corners, 2.2 mm/s at 1 s, 7 mm/s at 3 s: docs/validation.md) under
    # 1 % of the gravity-wave speed of one spacing, sqrt(g h) = 0.31 m/s
    x, sim = tank(top=HI[2] + 2 * H)
    sim.run(until=1.0)
    zs = x[:, 2].max() + H / 2
    exact = 1000.0 * 9.81 * (zs - sim.positions[:, 2])
    assert np.abs(sim.pressure - exact).max() < 0.01 * 1000.0 * 9.81 * zs
    assert np.abs(sim.velocities).max() < 0.01 * np.sqrt(9.81 * H)


def test_droplet_laplace_pressure():
    h = 1e-4
    d = fx.droplet(8 * h, h)
    sim = fx.FluidSimulation(d, None, spacing=h, surface_tension=0.07, gravity=(0, 0, 0))
    sim.run(steps=1)
    r_eq = (3 * len(d) / (4 * np.pi)) ** (1 / 3) * h
    p_in = sim.pressure[~sim.surface].mean()
    # Young-Laplace 2 gamma / R; 5 % is the tolerance (measured +1.6 % at R = 8 h when
    # written, +0.56 % on 2026-12-21)
    assert abs(p_in / (2 * 0.07 / r_eq) - 1) < 0.05
    # the mean surface curvature that makes that jump, 2 / R to the same 5 % (measured +0.56 %)
    kappa = sim.curvature[sim.surface]
    assert abs(kappa.mean() * r_eq / 2 - 1) < 0.05


def test_checkpoint_continues_bit_for_bit(tmp_path):
    # a sloshing start (tilted velocity field) so the state is not trivial
    x = fx.fluid_block(LO, HI, H)
    v = np.zeros_like(x)
    v[:, 0] = 0.05 * (x[:, 2] / HI[2])
    w = fx.box_walls(LO, HI, H, layers=3, top=HI[2] + 2 * H)
    a = fx.FluidSimulation(x, w, spacing=H, velocities=v, dt=1e-3)
    a.run(steps=10)
    a.save_checkpoint(tmp_path / "c.npz", meta={"k": 1})
    a.run(steps=10)
    b = fx.FluidSimulation(x, w, spacing=H, velocities=v, dt=1e-3)
    assert b.load_checkpoint(tmp_path / "c.npz") == {"k": 1}
    b.run(steps=10)
    assert b.step == a.step == 20
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.pressure, b.pressure)


def test_stencil_reuse_error_is_first_order_in_its_bound_and_resumes_bit_for_bit(tmp_path):
    # the sloshing start at a small fixed step (particles move ~5e-4 spacing per step): with
    # stencil_reuse = b a step keeps the last fitted stencils while no stencil has deformed by
    # more than b spacings, so the operators' consistency error is of order b and so is the
    # flow's departure from fitting every step. Measured after 60 steps: largest velocity
    # difference 3.7e-4 (b = 1e-3, 40 steps reused) and 3.0e-3 (b = 1e-2, 57 reused) of the
    # largest speed (5.0e-4 and 4.4e-3 before a reused step made its kept stencils exact for
    # linear fields at the current positions). Asserted: below b at each bound, and a ratio
    # of 5-20 between them
    # (first order: 10); a run resumed from a checkpoint inside a reuse continues bit for bit
    x = fx.fluid_block(LO, HI, H)
    v = np.zeros_like(x)
    v[:, 0] = 0.05 * (x[:, 2] / HI[2])
    w = fx.box_walls(LO, HI, H, layers=3, top=HI[2] + 2 * H)

    def make(b):
        return fx.FluidSimulation(x, w, spacing=H, velocities=v, dt=1e-4, pressure_tolerance=1e-12, stencil_reuse=b)

    ref = make(0.0)
    ref.run(steps=60)
    assert ref.timings()["stencil_reuses"] == 0
    umax = np.abs(ref.velocities).max()
    err = {}
    for b in (1e-3, 1e-2):
        s = make(b)
        s.run(steps=60)
        assert s.timings()["stencil_reuses"] >= 30
        err[b] = np.abs(s.velocities - ref.velocities).max() / umax
        assert 0.0 < err[b] < b
    assert 5.0 < err[1e-2] / err[1e-3] < 20.0
    a = make(1e-2)
    a.run(steps=25)
    a.save_checkpoint(tmp_path / "c.npz")
    a.run(steps=20)
    b = make(1e-2)
    b.load_checkpoint(tmp_path / "c.npz")
    b.run(steps=20)
    assert a.timings()["stencil_reuses"] >= 40
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.pressure, b.pressure)
    for bad in (-1e-3, 0.2, float("nan")):
        with pytest.raises(ValueError, match="stencil_reuse"):
            make(bad)
    with pytest.raises(ValueError, match="stencil_reuse"):
        fx.FluidSimulation(x, None, spacing=H, stencil_reuse=1e-3, periodic=(True, False, False),
                           bounds=((0.0, 0.0, 0.0), (0.06, 0.06, 0.2)))


def test_kept_stencils_follow_a_relaxing_tank_as_fitting_every_step_does():
    # a tank under gravity from a lattice jittered by 5 % of a spacing, at a small fixed step
    # (particles move ~1e-4 spacing per step), so that its large hydrostatic pressure meets
    # stencils kept since the fit (39 of 40 steps reused at b = 1e-3). Kept stencils are made
    # exact for linear fields at the current positions (docs/theory.md, stencil reuse):
    # after 40 steps the velocities depart from fitting every step by 9.8e-6 of their RMS
    # (RMS over the particles); uncorrected, as before, by 1.0e-4. Asserted below 3e-5.
    x = fx.fluid_block(LO, HI, H)
    x = x + np.random.default_rng(1).uniform(-0.05, 0.05, x.shape) * H
    w = fx.box_walls(LO, HI, H, layers=3, top=HI[2] + 2 * H)

    def make(b):
        return fx.FluidSimulation(x, w, spacing=H, dt=2e-5, pressure_tolerance=1e-12, stencil_reuse=b)

    ref = make(0.0)
    ref.run(steps=40)
    s = make(1e-3)
    s.run(steps=40)
    assert s.timings()["stencil_reuses"] == 39
    rms = lambda v: np.sqrt((v ** 2).sum(1).mean())  # noqa: E731
    assert rms(ref.velocities) > 0.0
    assert rms(s.velocities - ref.velocities) / rms(ref.velocities) < 3e-5


def test_reused_multigrid_gives_the_same_flow_and_resumes_bit_for_bit(tmp_path):
    # "amg:3": the hierarchy built at steps 0, 3, 6, ... and reused in between (rows matched
    # by particle). Same pressure equation to 1e-10, so after 7 steps the positions agree with
    # Jacobi's to the solves' tolerance (1e-9 of the column's height) in fewer products; a run
    # resumed from a checkpoint at step 6 (a multiple of 3) continues bit for bit
    from ferrox.validation.fluid import dam_break_setup

    def make(pc):
        fluid, walls, h = dam_break_setup(0.05, 12, 6)
        return fx.FluidSimulation(fluid, walls, spacing=h, dt=2e-4, pressure_tolerance=1e-10, pressure_preconditioner=pc)

    j = make("jacobi")
    j.run(steps=7)
    a = make("amg:3")
    a.run(steps=6)
    a.save_checkpoint(tmp_path / "c.npz")
    a.run(steps=1)
    assert a.last_report()["pressure_fallback"] is False
    assert np.abs(a.positions - j.positions).max() < 1e-9 * 0.1
    assert a.timings()["pressure_iterations"] < j.timings()["pressure_iterations"] / 2
    a.run(steps=3)
    b = make("amg:3")
    b.load_checkpoint(tmp_path / "c.npz")
    b.run(steps=4)
    assert b.step == a.step == 10
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.pressure, b.pressure)
    for bad in ("amg:1", "amg:x", "amg:", "ilu"):
        with pytest.raises(ValueError, match="pressure_preconditioner"):
            make(bad)


def test_ssor_pressure_preconditioner_gives_the_same_flow_in_fewer_applications():
    # the same dam break's first steps: block SSOR (one, two and three blocks) solves the same
    # pressure equation to 1e-10, so after 5 steps the positions agree with Jacobi's to the
    # solves' tolerance (1e-9 of the column's height); one block in under half Jacobi's
    # operator applications (each a forward and a backward sweep, about one product's work),
    # more blocks (block Jacobi between them) in more than one block, still fewer than Jacobi
    from ferrox.validation.fluid import dam_break_setup

    def make(pc):
        fluid, walls, h = dam_break_setup(0.05, 12, 6)
        return fx.FluidSimulation(fluid, walls, spacing=h, dt=2e-4, pressure_tolerance=1e-10, pressure_preconditioner=pc)

    j = make("jacobi")
    j.run(steps=5)
    its = {}
    for pc in ("ssor:1", "ssor", "ssor:3"):
        s = make(pc)
        s.run(steps=5)
        assert np.abs(s.positions - j.positions).max() < 1e-9 * 0.1, pc
        its[pc] = s.timings()["pressure_iterations"]
    jits = j.timings()["pressure_iterations"]
    assert its["ssor:1"] < jits / 2, (its, jits)
    assert its["ssor:1"] <= its["ssor"] <= its["ssor:3"] < jits, (its, jits)
    for bad in ("ssor:0", "ssor:x", "ssor:", "ssor:2000"):
        with pytest.raises(ValueError, match="pressure_preconditioner"):
            make(bad)


def test_instability_stops_with_the_last_good_state():
    # a time step far beyond the CFL limit for a fast jet: particles leave the bounds
    x = fx.fluid_block(LO, HI, H)
    v = np.zeros_like(x)
    v[:, 0] = 50.0
    sim = fx.FluidSimulation(x, None, spacing=H, velocities=v, dt=5e-3,
                             bounds=((-0.05, -0.05, -0.05), (0.2, 0.2, 0.2)))
    with pytest.raises(fx.SolverError, match="left the bounds.*last good step 0"):
        sim.run(steps=5, check_every=1)
    assert sim.step == 0
    assert np.array_equal(sim.positions, x)


@pytest.mark.parametrize("kw, field", [
    ({"spacing": -1.0}, "spacing"),
    ({"radius_factor": 1.5}, "radius_factor"),
    ({"viscosity": -1.0}, "viscosity"),
    ({"dt": "fast"}, "dt"),
    ({"cfl": 2.0}, "cfl"),
    ({"surface_threshold": 1.2}, "surface_threshold"),
    ({"pressure_preconditioner": "ilu"}, "pressure_preconditioner"),
    ({"smagorinsky": 0.5}, "smagorinsky"),
    ({"wall_law": np.ones(3, bool)}, "wall_law"),
])
def test_bad_input_names_the_field(kw, field):
    x = fx.fluid_block(LO, HI, H)
    args = {"spacing": H, **kw}
    with pytest.raises(ValueError, match=field):
        fx.FluidSimulation(x, None, **args)


def test_wall_builders():
    w = fx.box_walls(LO, HI, H, layers=2)
    # two layers around a 6 x 6 floor and sides up to the fluid top
    assert len(w) == (10 * 10 * 2) + (10 * 10 - 36) * 12
    assert np.allclose(np.linalg.norm(w.normals, axis=1), 1.0)
    floor = w.positions[:, 2] < 0
    inner = floor & np.all((w.positions[:, :2] > 0) & (w.positions[:, :2] < 0.06), axis=1)
    assert np.allclose(w.normals[inner], [0, 0, 1])
    c = fx.cylinder_walls((0, 0, 0), 0.02, 0.01, 0.002, layers=3)
    r = np.hypot(c.positions[:, 0], c.positions[:, 1])
    side = (c.positions[:, 2] > 0)
    assert np.all(r[side] >= 0.02) and np.all(r < 0.02 + 3 * 0.002)
    with pytest.raises(ValueError, match="normals"):
        fx.WallParticles(np.zeros((2, 3)), np.ones((2, 3)))


def _oscillating_droplet(viscosity):
    # n = 2 mode started by the divergence-free velocity u = A (-x, -y, 2z), no gravity; the
    # deformation <z^2> - (<x^2> + <y^2>) / 2 is fitted by C exp(-b t) sin(w t + phi) over two
    # periods. Returns (fitted omega, fitted b, Lamb's omega, Lamb's b).
    from scipy.optimize import curve_fit
    h, gamma, rho, amp = 1e-4, 0.07, 1000.0, 20.0
    d = fx.droplet(8 * h, h)
    u = amp * np.stack([-d[:, 0], -d[:, 1], 2 * d[:, 2]], axis=1)
    r_eq = (3 * len(d) / (4 * np.pi)) ** (1 / 3) * h
    omega = np.sqrt(8 * gamma / (rho * r_eq ** 3))
    sim = fx.FluidSimulation(d, None, spacing=h, velocities=u, surface_tension=gamma, gravity=(0, 0, 0),
                             viscosity=viscosity, dt_max=1e-4)
    ts, qs = [0.0], [0.0]
    while sim.time < 2 * 2 * np.pi / omega:
        sim.run(steps=4)
        x = sim.positions - sim.positions.mean(axis=0)
        ts.append(sim.time)
        qs.append((x[:, 2] ** 2).mean() - 0.5 * ((x[:, 0] ** 2).mean() + (x[:, 1] ** 2).mean()))
    f = lambda t, c, b, w, ph: c * np.exp(-b * t) * np.sin(w * t + ph)  # noqa: E731
    p, _ = curve_fit(f, np.array(ts), np.array(qs), p0=[max(qs), 5.0, omega, 0.0])
    return p[2], p[1], omega, 5 * viscosity / rho / r_eq ** 2


def test_oscillating_droplet_period_and_viscous_damping_vs_lamb():
    """Lamb (Hydrodynamics, sec. 275, 355): omega^2 = n (n - 1) (n + 2) gamma / (rho R^3) and
    damping (n - 1)(2n + 1) nu / R^2 for n = 2. Period within 5 % (the issue's; measured +3.8 %
    and +4.6 % at R = 8 h with the 2-spacing curvature fit, +3.0 / +3.8 % before it). The viscous part of the damping, the slope of the fitted rate
    against Lamb's between mu = 1e-3 and 1e-2, is 0.93 with the zero-tangential-stress surface
    condition (0.68 without it); the test asks for 0.85 to 1.15. The rest, about 6 / s at
    R = 8 h whatever the viscosity, is numerical (docs/validation.md)."""
    w1, b1, om, l1 = _oscillating_droplet(1e-3)
    w2, b2, _, l2 = _oscillating_droplet(1e-2)
    assert abs(om / w1 - 1) < 0.05 and abs(om / w2 - 1) < 0.05, (om, w1, w2)
    slope = (b2 - b1) / (l2 - l1)
    assert 0.85 < slope < 1.15, (b1, b2, l1, l2, slope)


def test_finer_drop_at_water_viscosity_keeps_its_surface():
    """The n = 2 drop at R = 12 h and mu = 1e-3 Pa s over two periods. With the curvature
    fitted over the stencils' whole radius a surface patch grew away in the second period: the
    kinetic energy off the mode's field A (-x, -y, 2z) went from 2e-11 to 2e-9 J within 2 ms
    and the oscillation's fitted damping came out negative (docs/validation.md). With the
    2-spacing fit it stays near 1e-12 J (at most 3.3e-12 J sampled every 40 steps): the test allows
    1e-10 J, 30x that and 20x below the unstable run's figure. Period within 5 % of Lamb's
    (measured +2.75 %), damping positive (measured 7.75 / s, Lamb 3.5 / s)."""
    from scipy.optimize import curve_fit
    h, gamma, rho, mu = 1e-4, 0.07, 1000.0, 1e-3
    d = fx.droplet(12 * h, h)
    u = 20.0 * np.stack([-d[:, 0], -d[:, 1], 2 * d[:, 2]], axis=1)
    r_eq = (3 * len(d) / (4 * np.pi)) ** (1 / 3) * h
    omega = np.sqrt(8 * gamma / (rho * r_eq ** 3))
    sim = fx.FluidSimulation(d, None, spacing=h, velocities=u, surface_tension=gamma, gravity=(0, 0, 0),
                             viscosity=mu, dt_max=1e-4)
    ts, qs, rest = [0.0], [0.0], []
    while sim.time < 2 * 2 * np.pi / omega:
        sim.run(steps=4)
        x = sim.positions - sim.positions.mean(axis=0)
        v = sim.velocities
        mode = np.stack([-x[:, 0], -x[:, 1], 2 * x[:, 2]], axis=1)
        a = (v * mode).sum() / (mode * mode).sum()
        rest.append(0.5 * rho * h ** 3 * ((v - a * mode) ** 2).sum())
        ts.append(sim.time)
        qs.append((x[:, 2] ** 2).mean() - 0.5 * ((x[:, 0] ** 2).mean() + (x[:, 1] ** 2).mean()))
    assert max(rest) < 1e-10, max(rest)
    f = lambda t, c, b, w, ph: c * np.exp(-b * t) * np.sin(w * t + ph)  # noqa: E731
    p, _ = curve_fit(f, np.array(ts), np.array(qs), p0=[max(qs), 5.0, omega, 0.0])
    assert abs(omega / p[2] - 1) < 0.05 and p[1] > 0, (omega, p)


def test_periodic_channel_poiseuille_and_its_input_checks():
    """Plane Poiseuille start-up, periodic in x and y, 10 layers across 2b = 10 mm, to
    t = 0.3 b^2/nu: within 2 % of the series solution (measured 1.3e-2 of the steady centre
    speed; second order, docs/validation.md; the Rust test checks the order)."""
    from ferrox.validation.fluid import poiseuille_exact
    b, nz, per = 0.005, 10, 8
    h = 2 * b / nz
    lo, hi = np.zeros(3), np.array([per * h, per * h, 2 * b])
    x = fx.fluid_block(lo, hi, h)
    w = fx.channel_walls(lo, hi, h)
    assert len(w) == 2 * 3 * per * per
    bounds = ((0, 0, -1.0), (hi[0], hi[1], 1.0))
    sim = fx.FluidSimulation(x, w, spacing=h, viscosity=1.0, gravity=(1.0, 0, 0), bounds=bounds,
                             periodic=(True, True, False), dt_max=1.0)
    nu = 1e-3
    sim.run(until=0.3 * b * b / nu)
    ex = poiseuille_exact(sim.positions[:, 2], sim.time, b, 1.0, nu)
    err = np.abs(sim.velocities[:, 0] - ex).max() / (b * b / (2 * nu))
    assert err < 0.02, err
    # every particle still inside the period box
    assert np.all((sim.positions[:, :2] >= 0) & (sim.positions[:, :2] < hi[:2]))
    with pytest.raises(ValueError, match="periodic"):
        fx.FluidSimulation(x, w, spacing=h, periodic=(True, True, False))  # no bounds
    with pytest.raises(ValueError, match="periodic"):
        fx.FluidSimulation(x, w, spacing=h, bounds=bounds, periodic=(True, False))
    with pytest.raises(ValueError, match="bounds"):  # a period shorter than two radii
        fx.FluidSimulation(x, w, spacing=h, bounds=((0, 0, -1.0), (4 * h, 4 * h, 1.0)), periodic=(True, True, False))


def _sliding_layer(speed, **kw):
    """A water layer 8 spacings deep (2 mm spacing) sliding at ``speed`` along x over a floor,
    periodic in x and y, gravity down, a free surface on top; fixed step 1e-4 s."""
    h, per = 2e-3, 8
    lo, hi = np.zeros(3), np.array([per * h, per * h, 8 * h])
    x = fx.fluid_block(lo, hi, h)
    w = fx.channel_walls(lo, hi, h)
    floor = w.normals[:, 2] > 0
    w = fx.WallParticles(w.positions[floor], w.normals[floor])
    v = np.zeros_like(x)
    v[:, 0] = speed
    bounds = ((0, 0, -1.0), (hi[0], hi[1], 1.0))
    sim = fx.FluidSimulation(x, w, spacing=h, velocities=v, dt=1e-4, bounds=bounds, periodic=(True, True, False),
                             pressure_tolerance=1e-12, **kw)
    return x, w, h, sim


def test_wall_law_takes_the_log_law_stress_off_the_first_layer():
    """A layer sliding at 1 m/s over a smooth floor, first layer at y = h / 2 = 1 mm: y+ ~ 45,
    inside the log region, where the viscous sublayer (0.1 mm) is far thinner than a spacing.
    After one step the first layer's x velocity, with the law minus without it, is
    -(u_tau^2 - nu U / y) / h dt, u_tau the root of U / u_tau = ln(y u_tau / nu) / 0.41 + 5.2
    found here by scipy (the law's stress on the particle's face h^2 in place of the
    sublayer's mu U / y); the rest of the layer the same to 1e-9 m/s. Tolerance 1e-6 relative:
    the two runs' pressures differ by the solver's 1e-12 only (the added force is along x
    and varies in z alone, so it has no divergence). At 1 mm/s (y+ ~ 1: a resolved
    sublayer) the law adds nothing: both runs the same bit for bit."""
    from scipy.optimize import brentq
    nu, U = 1e-6, 1.0
    x, w, h, off = _sliding_layer(U)
    *_, on = _sliding_layer(U, wall_law=True)
    off.run(steps=1)
    on.run(steps=1)
    first = x[:, 2] < h
    assert first.sum() == 64 and on.last_report()["wall_law"] == 64 and off.last_report()["wall_law"] == 0
    y = h / 2
    ut = brentq(lambda t: t * (np.log(y * t / nu) / 0.41 + 5.2) - U, 1e-4, 1.0)
    assert 11.0 < y * ut / nu < 100.0
    want = -(ut * ut - nu * U / y) / h * 1e-4
    du = on.velocities[:, 0] - off.velocities[:, 0]
    assert np.abs(du[first] / want - 1).max() < 1e-6, (du[first].min(), du[first].max(), want)
    assert np.abs(du[~first]).max() < 1e-9
    # the resolved sublayer: nothing added
    *_, off = _sliding_layer(1e-3)
    *_, on = _sliding_layer(1e-3, wall_law=np.ones(len(w), bool))
    off.run(steps=3)
    on.run(steps=3)
    assert on.last_report()["wall_law"] == 0
    assert np.array_equal(on.velocities, off.velocities) and np.array_equal(on.positions, off.positions)
    with pytest.raises(ValueError, match="wall_law"):
        _sliding_layer(U, wall_law=np.ones(len(w) + 1, bool))


def test_a_box_names_its_floor_for_the_wall_law():
    # a box 4 x 3 x 2 spacings inside, 2 wall layers, no lid: the floor is the 2 layers under
    # the 4 x 3 footprint (12 lattice points each; the edges' particles have slanted normals),
    # whose normals point up; no other wall particle's does
    h = 0.01
    w = fx.box_walls((0, 0, 0), (4 * h, 3 * h, 2 * h), h, layers=2)
    floor = w.wall_law("floor")
    assert floor.dtype == bool and floor.shape == (len(w),)
    assert np.allclose(w.normals[floor], [0, 0, 1]) and not np.any(w.normals[~floor][:, 2] > 0.999)
    assert np.all(w.positions[floor][:, 2] < 0) and floor.sum() == 24
    assert len(np.unique(w.positions[floor][:, :2], axis=0)) == 12
    assert w.wall_law("none") is None and w.wall_law("all") is True
    with pytest.raises(ValueError, match="wall_law = 'roof'.*'none', 'floor', 'all'"):
        w.wall_law("roof")


def test_smagorinsky_eddy_viscosity_of_a_sliding_layer():
    """The same layer (1 m/s): its only shear is against the floor, where the linear fit of
    the first layer sees the walls' zero velocity. nu_t = (C_s h)^2 |S| is zero with the
    model off, proportional to C_s^2 with it on (0.12 against 0.06: 4x to 1e-12), and the
    largest |S| it implies lies between the shear U / (3 h) of a profile spread over the
    influence radius and the U / (h / 2) of one over the half spacing to the wall's surface."""
    *_, off = _sliding_layer(1.0)
    off.run(steps=1)
    assert off.last_report()["eddy_viscosity_max"] == 0.0
    nuts = []
    for cs in (0.06, 0.12):
        _, _, h, sim = _sliding_layer(1.0, smagorinsky=cs)
        sim.run(steps=1)
        nuts.append(sim.last_report()["eddy_viscosity_max"])
    assert abs(nuts[1] / nuts[0] - 4.0) < 1e-12
    smax = nuts[1] / (0.12 * h) ** 2
    assert 1.0 / (3 * h) < smax < 1.0 / (h / 2), smax


def test_multigrid_pressure_preconditioner_gives_the_same_flow_in_fewer_products():
    # the first steps of a dam break (12 x 24 x 6 column, 1728 unknowns): both preconditioners
    # solve the same pressure equation to a relative residual of 1e-10, so after 5 steps the
    # positions agree to the solves' tolerance (1e-9 of the column's height); the multigrid
    # cycle (ferrox_core::amg) needs fewer BiCGStab(2) products than the diagonal
    from ferrox.validation.fluid import dam_break_setup

    runs = {}
    for pc in ("jacobi", "amg"):
        fluid, walls, h = dam_break_setup(0.05, 12, 6)
        sim = fx.FluidSimulation(fluid, walls, spacing=h, dt=2e-4, pressure_tolerance=1e-10, pressure_preconditioner=pc)
        sim.run(steps=5)
        assert sim.last_report()["pressure_fallback"] is False  # the multigrid did the solve
        runs[pc] = (sim.positions.copy(), sim.timings()["pressure_iterations"])
    (xj, itj), (xa, ita) = runs["jacobi"], runs["amg"]
    assert np.abs(xa - xj).max() < 1e-9 * 0.1
    assert ita < itj / 2, (ita, itj)
