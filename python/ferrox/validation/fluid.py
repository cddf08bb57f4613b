"""WLSM fluid validations at full size (``make validate --only fluid_*``): the dam break
against Martin & Moyce (1952), the hydrostatic tank, the static and oscillating droplets."""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

import ferrox as fx

# Martin & Moyce (1952), Phil. Trans. R. Soc. A 244, 312-324, Fig. 3, n^2 = 2, a = 2.25 in:
# surge front Z = x / a against T = t sqrt(2 g / a), as digitized in the PySPH examples
# (pysph/examples/db_exp_data.py).
MARTIN_MOYCE_T = np.array([0.832, 1.219, 1.997, 2.547, 3.345, 4.034, 4.418, 5.091, 5.685, 6.306])
MARTIN_MOYCE_Z = np.array([1.217, 1.474, 2.292, 2.995, 4.134, 4.944, 5.881, 6.980, 7.945, 8.966])


def surge_front(x: np.ndarray, spacing: float, link: float = 1.5) -> float:
    """x of the foremost fluid particle still connected to the bulk (the largest cluster of
    particles linked closer than ``link`` spacings), plus half a spacing [m]."""
    tree = cKDTree(x)
    pairs = tree.query_pairs(link * spacing, output_type="ndarray")
    n = len(x)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    big = np.bincount(lab).argmax()
    return float(x[lab == big, 0].max() + 0.5 * spacing)


def dam_break_setup(a: float, n_per_a: int, width_particles: int, length_a: float = 4.0,
                    height_a: float = 3.0, radius_factor: float = 2.6):
    """Column a wide, 2a tall against the left wall of a tank ``length_a`` a long (3-D, a
    channel ``width_particles`` spacings wide between side walls)."""
    h = a / n_per_a
    w = width_particles * h
    fluid = fx.fluid_block((0, 0, 0), (a, w, 2 * a), h)
    walls = fx.box_walls((0, 0, 0), (length_a * a, w, height_a * a), h,
                         layers=int(math.ceil(radius_factor)), lid=False)
    return fluid, walls, h


def dam_break(n_per_a: int = 20, width_particles: int = 4, t_end: float = 3.0, a: float = 0.05715,
              pressure_preconditioner: str = "amg", smagorinsky: float = 0.0, wall_law: str = "none"):
    """Front Z(T) vs Martin & Moyce up to T = ``t_end`` (the front reaches the far wall at
    Z = 4 near T = 3); ``smagorinsky``: the eddy viscosity's C_s (0 = water's viscosity alone);
    ``wall_law``: the walls with the log law, "none", "floor" or "all"."""
    g = 9.81
    fluid, walls, h = dam_break_setup(a, n_per_a, width_particles)
    sim = fx.FluidSimulation(fluid, walls, spacing=h, density=1000.0, viscosity=1e-3, dt="adaptive",
                             cfl=0.2, dt_max=1e-3, pressure_preconditioner=pressure_preconditioner, smagorinsky=smagorinsky,
                             wall_law=walls.wall_law(wall_law))
    scale = math.sqrt(2 * g / a)
    rows, t0, failure = [], time.perf_counter(), None
    T = 0.0
    while T < t_end - 1e-9:
        T = min(t_end, T + 0.1)
        try:
            sim.run(until=T / scale)
        except fx.SolverError as e:
            failure = str(e)
            break
        rows.append({"T": sim.time * scale, "Z": surge_front(sim.positions, h) / a,
                     "pressure_iterations": sim.last_report()["pressure_iterations"]})
    Ts = np.array([r["T"] for r in rows])
    Zs = np.array([r["Z"] for r in rows])
    sel = (MARTIN_MOYCE_T <= Ts.max()) & (MARTIN_MOYCE_Z < 3.9) if len(Ts) else np.zeros(0, bool)
    ours = np.interp(MARTIN_MOYCE_T[sel], Ts, Zs) if len(Ts) else np.zeros(0)
    rel = ours / MARTIN_MOYCE_Z[sel] - 1
    return {"n_per_a": n_per_a, "width_particles": width_particles, "smagorinsky": smagorinsky, "wall_law": wall_law, "fluid_particles": len(fluid),
            "wall_particles": len(walls), "steps": sim.step, "wall_s": time.perf_counter() - t0,
            "failure": failure, "series": rows, "compare_T": MARTIN_MOYCE_T[sel].tolist(),
            "compare_Z_ours": ours.tolist(), "compare_Z_mm": MARTIN_MOYCE_Z[sel].tolist(),
            "rel_error": rel.tolist(), "max_abs_rel_error": float(np.abs(rel).max()) if len(rel) else None,
            "timings": sim.timings()}


def hydrostatic(n_side: int = 12, depth: int = 24, h: float = 0.01, t_end: float = 1.0):
    """Tank at rest for 1 s: pressure vs rho g depth and the largest speed, with walls ending
    at the fluid level and rising two spacings above it."""
    out = {}
    hi = (n_side * h, n_side * h, depth * h)
    x = fx.fluid_block((0, 0, 0), hi, h)
    for name, top in (("walls_to_surface", hi[2]), ("walls_above_surface", hi[2] + 2 * h)):
        w = fx.box_walls((0, 0, 0), hi, h, layers=3, top=top)
        sim = fx.FluidSimulation(x, w, spacing=h, dt=2e-3)
        sim.run(until=t_end)
        zs = hi[2]
        exact = 1000.0 * 9.81 * (zs - sim.positions[:, 2])
        out[name] = {"max_pressure_error_of_bottom": float(np.abs(sim.pressure - exact).max() / (1000 * 9.81 * zs)),
                     "max_speed_m_s": float(np.abs(sim.velocities).max()), "t_s": sim.time}
    return out


def droplets(gamma: float = 0.07, h: float = 1e-4):
    """Static droplet Laplace pressure at several radii, and the n = 2 oscillation period and
    damping vs Lamb at two viscosities."""
    from scipy.optimize import curve_fit
    out = {"static": [], "oscillating": []}
    for nr in (6, 8, 12):
        d = fx.droplet(nr * h, h)
        sim = fx.FluidSimulation(d, None, spacing=h, surface_tension=gamma, gravity=(0, 0, 0))
        sim.run(steps=1)
        r_eq = (3 * len(d) / (4 * math.pi)) ** (1 / 3) * h
        p_in = float(sim.pressure[~sim.surface].mean())
        out["static"].append({"R_over_h": r_eq / h, "p_in_Pa": p_in, "laplace_Pa": 2 * gamma / r_eq,
                              "rel_error": p_in / (2 * gamma / r_eq) - 1})
    for nr, mu in ((8, 1e-3), (8, 1e-2), (12, 1e-3)):
        d = fx.droplet(nr * h, h)
        u = 20.0 * np.stack([-d[:, 0], -d[:, 1], 2 * d[:, 2]], axis=1)
        r_eq = (3 * len(d) / (4 * math.pi)) ** (1 / 3) * h
        omega = math.sqrt(8 * gamma / (1000.0 * r_eq ** 3))
        beta = 5 * mu / 1000.0 / r_eq ** 2
        sim = fx.FluidSimulation(d, None, spacing=h, velocities=u, surface_tension=gamma, gravity=(0, 0, 0),
                                 viscosity=mu, dt_max=1e-4)
        ts, qs, failure = [0.0], [0.0], None
        while sim.time < 2 * 2 * math.pi / omega:
            try:
                sim.run(steps=4)
            except fx.SolverError as e:
                failure = str(e)
                break
            x = sim.positions - sim.positions.mean(axis=0)
            ts.append(sim.time)
            qs.append((x[:, 2] ** 2).mean() - 0.5 * ((x[:, 0] ** 2).mean() + (x[:, 1] ** 2).mean()))
        f = lambda t, c, b, w, ph: c * np.exp(-b * t) * np.sin(w * t + ph)  # noqa: E731
        p, _ = curve_fit(f, np.array(ts), np.array(qs), p0=[max(qs), beta, omega, 0.0])
        out["oscillating"].append({"R_over_h": r_eq / h, "viscosity_Pa_s": mu, "period_rel_error": omega / p[2] - 1,
                                   "damping_per_s": p[1], "lamb_damping_per_s": beta,
                                   "damping_rel_error": p[1] / beta - 1, "fitted_until_s": ts[-1],
                                   "periods_fitted": ts[-1] * omega / (2 * math.pi), "failure": failure})
    return out


def poiseuille_exact(z, t: float, b: float, g: float, nu: float, terms: int = 200):
    """Start-up of plane Poiseuille flow between walls at z = 0 and 2b, driven by an
    acceleration g along x from rest (series solution; Morris, Fox & Zhu, J. Comput. Phys. 136,
    1997, eq. 21): u(z, t) [m/s]."""
    zeta = np.asarray(z, float) - b
    u = g / (2 * nu) * (b * b - zeta ** 2)
    for n in range(terms):
        m = 2 * n + 1
        u -= (16 * g * b * b / (nu * math.pi ** 3) * (-1) ** n / m ** 3 * np.cos(m * math.pi * zeta / (2 * b))
              * math.exp(-m * m * math.pi ** 2 * nu * t / (4 * b * b)))
    return u


def poiseuille(layers=(10, 20, 40), times=(0.1, 0.5, 1.0, 3.0), b: float = 0.005, period: int = 8,
               viscosity: float = 1.0, density: float = 1000.0, g: float = 1.0, out=None):
    """The viscous check: start-up of plane Poiseuille flow in a channel periodic in x and y,
    ``layers`` particles across 2b, errors of u_x against the series solution at ``times``
    (in units of b^2 / nu) relative to the steady centre speed g b^2 / (2 nu), and the
    observed order between the two finest resolutions."""
    nu = viscosity / density
    umax = g * b * b / (2 * nu)
    tnu = b * b / nu
    rows, profiles = [], {}
    for nz in layers:
        h = 2 * b / nz
        lo, hi = np.zeros(3), np.array([period * h, period * h, 2 * b])
        x = fx.fluid_block(lo, hi, h)
        w = fx.channel_walls(lo, hi, h)
        sim = fx.FluidSimulation(x, w, spacing=h, density=density, viscosity=viscosity, gravity=(g, 0, 0),
                                 bounds=((0, 0, -1.0), (hi[0], hi[1], 1.0)), periodic=(True, True, False), dt_max=1.0)
        t0 = time.perf_counter()
        for tt in times:
            sim.run(until=tt * tnu)
            z = sim.positions[:, 2]
            ex = poiseuille_exact(z, sim.time, b, g, nu)
            err = np.abs(sim.velocities[:, 0] - ex) / umax
            cross = np.abs(sim.velocities[:, 1:]).max() / umax
            rows.append({"layers": nz, "t_over_tnu": sim.time / tnu, "max_error": float(err.max()),
                         "rms_error": float(np.sqrt((err ** 2).mean())), "max_cross_flow": float(cross),
                         "particles": len(x), "seconds": time.perf_counter() - t0})
            profiles[(nz, tt)] = (z.copy(), sim.velocities[:, 0].copy())
    f = [r for r in rows if r["t_over_tnu"] > 0.99 * times[-1]]
    order = math.log(f[-2]["max_error"] / f[-1]["max_error"]) / math.log(layers[-1] / layers[-2])
    if out is not None:
        from ferrox.plot import scatter_lines
        zz = np.linspace(0, 2 * b, 200)
        curves = {f"series t = {tt} b^2/nu": (zz * 1e3, poiseuille_exact(zz, tt * tnu, b, g, nu) * 1e3) for tt in times}
        pts = {f"ferrox {layers[0]} layers, t = {tt}": (profiles[(layers[0], tt)][0] * 1e3, profiles[(layers[0], tt)][1] * 1e3)
               for tt in times}
        scatter_lines(out / "poiseuille_profiles.png", curves, pts, "z [mm]", "u_x [mm/s]",
                      "Plane Poiseuille start-up, periodic channel")
    return {"rows": rows, "order_at_last_time": order}
