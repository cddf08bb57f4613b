"""Full-size DEM validation figures (``make validate --only dem_*``): the Rust suite's analytic
checks at more resolutions and onset phases."""

from __future__ import annotations

import math

import numpy as np

import ferrox as fx

R, RHO = 0.25e-3, 7780.0
MASS = RHO * 4 / 3 * math.pi * R**3


def _head_on(e, dt, gap):
    c = fx.LinearSpringDashpot(k=800.0, restitution=e, friction=0.8)
    tc = c.contact_time(MASS / 2)
    v0 = 0.1
    sp = fx.Spheres([[-R - gap / 2, 0, 0], [R + gap / 2, 0, 0]], R, RHO, velocities=[[v0, 0, 0], [-v0, 0, 0]])
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fx.TimestepWarning)
        sim = fx.DEMSimulation(sp, c, gravity=(0, 0, 0), dt=dt)
    steps, t_in, t_out = int((gap / (2 * v0) + 3 * tc) / dt) + 2, None, None
    for _ in range(steps):
        sim.run(1, check_every=1)
        x = sim.positions
        touching = x[1, 0] - x[0, 0] < 2 * R
        if touching and t_in is None:
            t_in = sim.time
        if not touching and t_in is not None and t_out is None:
            t_out = sim.time
    v = sim.velocities
    return (v[1, 0] - v[0, 0]) / (2 * v0), (t_out - t_in) / tc, tc


def restitution_vs_resolution():
    """Measured e over 16 onset phases (initial gaps) per resolution, e = 0.6; the thesis's
    dt = 4 us gives 14.2 steps per contact."""
    rows = []
    c = fx.LinearSpringDashpot(k=800.0, restitution=0.6, friction=0.8)
    tc = c.contact_time(MASS / 2)
    for spc in [5, 10, tc / 4e-6, 20, 50, 100]:
        dt = tc / spc
        es = [_head_on(0.6, dt, 1e-7 + k / 16 * 2 * 0.1 * dt)[0] for k in range(16)]
        err = (np.array(es) - 0.6) / 0.6
        rows.append({"steps_per_contact": spc, "dt_s": dt, "mean_rel_error": float(err.mean()),
                     "max_abs_rel_error": float(np.abs(err).max())})
    return {"e": 0.6, "contact_time_s": tc, "rows": rows}


def energy_drift():
    """e = 1, mu = 0: eight balls in a 2 mm box under gravity, 1e5 steps; drift measured at an
    instant with no open contact, per resolution."""
    c = fx.LinearSpringDashpot(k=800.0, restitution=1.0, friction=0.0)
    tc = c.contact_time(MASS / 2)
    x = np.array([[0.4e-3 + 0.6e-3 * (k % 2) + 0.1e-3 * k / 8, 0.4e-3 + 0.6e-3 * ((k // 2) % 2), 0.5e-3 + 0.7e-3 * (k // 4)]
                  for k in range(8)])
    v = np.array([[0.05 * ((i * 7) % 5) - 0.1, 0.03 * ((i * 3) % 4) - 0.05, 0.02 * i - 0.07] for i in range(8)])
    rows = []
    for spc in [25, 50, 100, 200, 400, 800]:
        sim = fx.DEMSimulation(fx.Spheres(x, R, RHO, velocities=v), c, walls=[fx.BoxWall((0, 0, 0), (2e-3,) * 3)], dt=tc / spc)
        e0 = sim.kinetic_energy() + sim.potential_energy()
        sim.run(100_000, check_every=1000)
        k = 0
        while sim.contact_counts() != (0, 0) and k < 50_000:
            sim.run(1)
            k += 1
        e1 = sim.kinetic_energy() + sim.potential_energy()
        rows.append({"steps_per_contact": spc, "simulated_s": sim.time, "relative_drift": (e1 - e0) / abs(e0)})
    return {"rows": rows}
