"""Full-size ferrofluid validations (``make validate --only ferrofluid_force,ferrofluid_dome``):
the total magnetic force on a fluid body at rest against the reaction on the magnet at two
resolutions, and the coarse dome (the demo case) to 0.1 s under two readings of the thesis's
magnet placement."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import ferrox as fx


def slab(n, s, gap):
    """Centres and outward area vectors of a box of n particles (spacing s) whose bottom is
    ``gap`` above the top of a 10 mm cube magnet centred at the origin."""
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), axis=-1).reshape(-1, 3)
    x = (idx + 0.5) * s
    x[:, 0] -= n[0] * s / 2
    x[:, 1] -= n[1] * s / 2
    x[:, 2] += 0.005 + gap
    area = np.zeros_like(x)
    for d in range(3):
        area[idx[:, d] == 0, d] -= s * s
        area[idx[:, d] == n[d] - 1, d] += s * s
    return x, area


def force() -> dict:
    mag = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01,) * 3, polarization=(0, 0, 0.3))
    m = fx.FerrofluidMagnetics([mag], chi=0.5, solve="direct")
    rows = []
    for n, s in (((12, 12, 4), 1e-3), ((24, 24, 8), 5e-4)):
        x, a = slab(n, s, 0.003)
        c = fx.ferrofluid_force_check(m, x, a, spacing=s)
        ref = float(c["reference"][2])
        rows.append({"spacing_m": s, "particles": len(x), "reference_N": ref,
                     "elementwise_rel": float(c["elementwise"][2] / ref - 1),
                     "kelvin_as_fluid_rel": float((c["kelvin_volume"] + c["kelvin_half_layer"] + c["kelvin_traction"])[2] / ref - 1),
                     "kelvin_to_centres_rel": float((c["kelvin_volume"] + c["kelvin_traction"])[2] / ref - 1),
                     "traction_share": float(c["kelvin_traction"][2] / ref),
                     "thesis_rel": float(c["thesis"][2] / ref - 1)})
    return {"rows": rows}


def dome(out: Path) -> dict:
    from ferrox.cases import ferrofluid_dome_coarse
    from ferrox.config import load_case
    from ferrox.fluidcase import run_fluid_case
    res = {}
    for tag, sets in (("gap 10 mm to the magnet's top face", []),
                      ("gap 5 mm (the magnet's centre 10 mm below)", ["magnetics.magnet_gap=0.005"]),
                      ("thesis force, gap 10 mm", ["magnetics.force='thesis'"])):
        case = load_case(ferrofluid_dome_coarse().model_dump(exclude_none=True), sets)
        folder = out / ("dome_" + "".join(ch if ch.isalnum() else "_" for ch in tag)[:40])
        try:
            s = run_fluid_case(case, folder, echo=lambda m: None, progress=False)
        except fx.SolverError as e:
            s = {"status": f"stopped: {e}"[:300], "timings_s": {"run": float("nan")}}
        if not (folder / "series.csv").exists():
            res[tag] = {"status": s["status"]}
            continue
        tab = np.genfromtxt(folder / "series.csv", delimiter=",", names=True)
        t, c = tab["time_s"], tab["center_height_m"]
        res[tag] = {"status": s["status"], "final_time_s": float(t[-1]),
                    "center_height_mm_at_0.05s": float(np.interp(0.05, t, c) * 1e3) if t[-1] >= 0.05 else None,
                    "center_height_mm_at_0.1s": float(c[-1] * 1e3), "max_center_height_mm": float(c.max() * 1e3),
                    "wall_level_change_mm_at_0.1s": float(tab["wall_level_change_m"][-1] * 1e3),
                    "run_seconds": s["timings_s"]["run"]}
    return res


def hold(out: Path, t_end=0.01, grouping: str = "bin") -> dict:
    """What holding the magnetization between solves costs: a small dome (6 mm dish, 2 mm
    layer, 0.5 mm spacing, 1 mm voxels, magnet 3 mm below) at the thesis's fixed dt = 2e-5 s,
    solved every step and with the displacement criterion at several bounds; the centre
    height against the every-step run (of the same grouping), the solves, the change each
    update found. ``grouping``: "bin" (the thesis's voxels) or "smooth"."""
    from ferrox.cases import ferrofluid_dome_coarse
    from ferrox.config import load_case
    from ferrox.fluidcase import run_fluid_case
    small = ["geometry.container_radius=0.006", "geometry.depth=0.002", "geometry.wall_height=0.005",
             "fluid.spacing=0.0005", "magnetics.magnet_gap=0.003", "magnetics.voxel=0.001", "run.dt=2e-5",
             f"run.t_end={t_end}", "run.output_every=0.001", "run.checkpoint_every=100000",
             f"magnetics.grouping={grouping}"]
    rows, ref = [], None
    for bound in (0.0, 0.05, 0.1, 0.2, 0.5):
        sets = small + (["magnetics.every=1000", f"magnetics.resolve_displacement={bound}"] if bound else [])
        case = load_case(ferrofluid_dome_coarse().model_dump(exclude_none=True), sets)
        folder = out / f"hold_{grouping}_{bound:g}"
        s = run_fluid_case(case, folder, echo=lambda m: None, progress=False)
        tab = np.genfromtxt(folder / "series.csv", delimiter=",", names=True)
        c = tab["center_height_m"]
        if ref is None:
            ref = c
        st = s["magnetics"]
        rows.append({"resolve_displacement": bound, "steps": s["steps"], "solves": st["solves"],
                     "hold_change_mean": st["hold_change_mean"], "hold_change_max": st["hold_change_max"],
                     "center_height_mm_end": float(c[-1] * 1e3),
                     "center_height_rel_to_every_step_max": float(np.max(np.abs(c[1:] / ref[1:] - 1))),
                     "solve_s": st["solve_seconds"], "run_s": s["timings_s"]["run"]})
    return {"rows": rows}


def equilibrium(spacing=1e-3, radius=0.02, depth=0.005, gap=0.010, t_end=0.6, viscosity=0.09) -> dict:
    """The dome at rest: with the fluid settled, the free surface is an equipotential of
    rho g z - phi - mu0 M_n^2 / 2 + gamma kappa (phi = mu0 |M|^2 / (2 chi), the Kelvin
    potential; the normal traction and capillary pressure from the surface condition). The
    spread of that sum over the upward-facing free surface, against the spread of its magnetic
    part (what lifts the surface), and the ratio of rho g dz to the change of the rest between
    the axis and an outer band (1 at equilibrium), measure how well the coupled state
    balances."""
    import time as _time
    chi, rho, gamma = 0.5, 1400.0, 0.03
    x = fx.cylinder_fluid((0, 0, 0), radius, depth, spacing)
    w = fx.cylinder_walls((0, 0, 0), radius, 3 * depth, spacing, layers=4)
    mag = fx.CuboidMagnet(center=(0, 0, -gap - 0.005), size=(0.01,) * 3, polarization=(0, 0, 0.5))
    sim = fx.FluidSimulation(x, w, spacing=spacing, density=rho, viscosity=viscosity, surface_tension=gamma,
                             gravity=(0, 0, -9.8), radius_factor=3.1,
                             magnetics=fx.FerrofluidMagnetics([mag], chi=chi, voxel=2 * spacing))
    t0 = _time.perf_counter()
    hist = []
    while sim.time < t_end:
        sim.run(until=min(t_end, sim.time + 0.05))
        hist.append((sim.time, float(np.linalg.norm(sim.velocities, axis=1).max())))
    xs, m = sim.positions, sim.magnetization
    r = np.hypot(xs[:, 0], xs[:, 1])
    top = sim.surface & (xs[:, 2] > 0.5 * depth) & (r < radius - 4 * spacing)
    nz = np.zeros(len(xs))
    nz[top] = 1.0  # upward normal (the dome's slopes are a few degrees)
    # phi where the solver applies it: half a spacing above the surface particles
    # (sim.magnetic_force is grad phi)
    phi = fx.MU0 * (m ** 2).sum(1) / (2 * chi) + 0.5 * spacing * sim.magnetic_force[:, 2]
    trac = fx.MU0 * m[:, 2] ** 2 / 2
    z_top = xs[:, 2] + 0.5 * spacing
    mag_part = phi + trac
    total = rho * 9.8 * z_top - mag_part + gamma * sim.curvature
    c = center_height_of(xs, depth, spacing)
    # the balance between the axis (r < 2 mm) and the outer band (the last 4 mm before the
    # 4 spacings next to the wall): rho g dz against d(phi + traction - gamma kappa)
    bands = {}
    for name, sel in (("axis", top & (r < 0.002)), ("outer", top & (r >= radius - 8 * spacing) & (r < radius - 4 * spacing))):
        bands[name] = (float((rho * 9.8 * z_top)[sel].mean()), float((mag_part - gamma * sim.curvature)[sel].mean()))
    ratio = (bands["axis"][0] - bands["outer"][0]) / (bands["axis"][1] - bands["outer"][1])
    v = np.linalg.norm(sim.velocities, axis=1)
    return {"balance_ratio_axis_to_outer": ratio, "mean_speed_m_per_s": float(v.mean()),
            "speed_p99_m_per_s": float(np.percentile(v, 99)), "spacing_m": spacing, "fluid": len(x), "t_end_s": t_end, "wall_seconds": _time.perf_counter() - t0,
            "max_speed_history": hist, "center_height_mm": c * 1e3,
            "magnetic_part_spread_Pa": float(np.ptp(mag_part[top])),
            "gravity_part_spread_Pa": float(np.ptp(rho * 9.8 * z_top[top])),
            "balance_spread_Pa": float(np.ptp(total[top])),
            "balance_rms_Pa": float(np.std(total[top])),
            "surface_particles": int(top.sum())}


def center_height_of(x, depth, spacing):
    from ferrox.fluidcase import center_height
    return center_height(x, depth, spacing)


def reuse_ensemble(seeds=(0, 1, 2), bounds=(0.0, 1e-3), jitter=1e-6, t_end=0.01, spacing=1e-3) -> dict:
    """Is stencil reuse's effect on the fixed-step dome inside the run's own spread? The dome
    case (thesis Table 3.1) at ``spacing``, dt 2e-5 s, pressure tolerance 1e-10, to ``t_end``;
    each seed moves every initial fluid coordinate by a uniform random amount of at most
    ``jitter`` spacings (seed None: the lattice as built), and each start runs with every
    stencil-reuse bound. Reports the centre height at the end per run, and per bound the mean
    and the standard deviation over the starts."""
    import time as _time
    from ferrox.cases import ferrofluid_dome
    from ferrox.config import load_case
    from ferrox.fluidcase import _simulation, build
    case = load_case(ferrofluid_dome().model_dump(exclude_none=True), [f"fluid.spacing={spacing}"])
    x0, w, v = build(case)
    rows = []
    for seed in (None, *seeds):
        x = x0.copy()
        if seed is not None:
            x += np.random.default_rng(seed).uniform(-jitter, jitter, x.shape) * spacing
        for b in bounds:
            case_b = case.model_copy(update={"fluid": case.fluid.model_copy(update={"stencil_reuse": b})})
            sim = _simulation(case_b, x, w, v)
            t0 = _time.perf_counter()
            sim.run(until=t_end)
            c = center_height_of(sim.positions, case.geometry.depth, spacing)
            rows.append({"seed": seed, "stencil_reuse": b, "center_height_um": c * 1e6, "steps": sim.step,
                         "stencils_reused": int(sim.timings()["stencil_reuses"]),
                         "wall_seconds": _time.perf_counter() - t0})
            print(f"  seed {seed} b {b:g}: {c * 1e6:.2f} um, {rows[-1]['wall_seconds']:.0f} s", flush=True)
    stats = {}
    for b in bounds:
        c = np.array([r["center_height_um"] for r in rows if r["stencil_reuse"] == b])
        stats[f"{b:g}"] = {"mean_um": float(c.mean()), "std_um": float(c.std(ddof=1)), "runs": len(c)}
    return {"jitter_spacings": jitter, "t_end_s": t_end, "spacing_m": spacing, "rows": rows, "by_bound": stats}
