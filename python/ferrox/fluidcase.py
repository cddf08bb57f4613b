"""Fluid cases (``ferrox run CASE.toml`` with ``kind = "fluid"``): the WLSM solver on one of
the validation scenarios, into a run folder.

Scenarios: ``dam_break`` (a column ``column_width`` a wide and ``column_height`` tall against
the left wall of a tank, 3-D, a channel ``channel_width`` wide between side walls; the surge
front against Martin & Moyce 1952), ``tank`` (a tank at rest: hydrostatic pressure),
``droplet`` (a free droplet without gravity; static, or oscillating in its n = 2 mode when
``oscillation_rate`` > 0: Laplace pressure and Lamb's period), ``dome`` (a ferrofluid layer
``depth`` deep in a cylinder of ``container_radius`` above magnets: the thesis's Ch. 3; needs
the ``magnetics`` section; ``series.csv`` holds ``center_height_m``, the rise of the free
surface at the axis above its initial level).

The run folder holds ``case.resolved.toml``, ``log.txt``, ``series.csv`` (``time_s`` and the
scenario's observables, e.g. ``front_x_m`` for the dam break), ``fluid_*.vtu`` + ``fluid.pvd``
(VTK series: pressure, velocity, free-surface flag; with magnetics also the magnetization and
the magnetic force density), plots (PNG; the dome also cross-sections) and ``summary.json``; long runs
write ``checkpoint.npz`` every ``run.checkpoint_every`` steps (atomically) and continue from it
with ``ferrox resume RUN_DIR``. A run that goes unstable stops with its message, keeping the
last good state in ``checkpoint.npz``.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path
from typing import Literal

import numpy as np
import tomli_w
from pydantic import Field, model_validator

from . import fluid as fl
from .config import CoilSpec, ConductorSpec, MagnetSpec, Vec3, _Strict  # noqa: F401
from .interrupt import RunInterrupted, StopRequest
from .io import write_csv, write_points_vtp, write_text
from .magnetics import PartialCells


class FluidSpec(_Strict):
    density: float = Field(1000.0, gt=0, description="[kg/m^3]")
    viscosity: float = Field(1e-3, ge=0, description="dynamic viscosity [Pa s]")
    surface_tension: float = Field(0.0, ge=0, description="[N/m]")
    spacing: float = Field(gt=0, description="initial particle spacing h [m]")
    radius_factor: float = Field(2.6, ge=2.0, le=5.0, description="influence radius R / h")
    collision_distance: float = Field(fl.COLLISION_DISTANCE, ge=0.0, lt=1.0, description="collision stabilizer: distance / h "
                                      "below which approaching particles collide (0 = off)")
    collision_restitution: float = Field(fl.COLLISION_RESTITUTION, ge=0.0, le=1.0, description="restitution of those collisions")
    stencil_reuse: float = Field(0.0, ge=0.0, le=0.1, description="keep the fitted WLSM stencils while no stencil has "
                                 "deformed by more than this many spacings since its fit (0 = fit every step)")
    smagorinsky: float = Field(0.0, ge=0.0, le=0.3, description="Smagorinsky constant C_s of the sub-particle-scale eddy "
                               "viscosity nu_t = (C_s h)^2 |S| (0 = off; 0.12 is DualSPHysics's)")
    wall_law: Literal["none", "floor", "all"] = Field("none", description="walls whose first fluid layer takes the "
                                                      "smooth-wall log law's stress: none (no-slip, molecular viscosity "
                                                      "alone), the floor (walls facing +z) or every wall")


class GeometrySpec(_Strict):
    column_width: float | None = Field(None, gt=0, description="dam break: column width a [m]")
    column_height: float | None = Field(None, gt=0, description="dam break: column height [m]")
    tank_length: float | None = Field(None, gt=0, description="dam break / tank: tank length along x [m]")
    tank_height: float | None = Field(None, gt=0, description="dam break: wall height [m]")
    channel_width: float | None = Field(None, gt=0, description="dam break / tank: width along y [m]")
    depth: float | None = Field(None, gt=0, description="tank: fluid depth [m]")
    radius: float | None = Field(None, gt=0, description="droplet: radius [m]")
    oscillation_rate: float = Field(0.0, ge=0, description="droplet: n = 2 mode started by u = rate (-x, -y, 2z) [1/s]")
    container_radius: float | None = Field(None, gt=0, description="dome: inner radius of the cylinder [m] (axis z, floor z = 0)")
    wall_height: float | None = Field(None, gt=0, description="dome: height of the cylinder wall above the floor [m] (default 3 x depth)")


class FerrofluidSpec(_Strict):
    """The fluid is a ferrofluid: every particle a cube element (side = spacing) of the method
    of moments, in the field of ``magnets`` / ``conductors`` / ``coils`` / ``applied_H``."""
    mu_r: float = Field(gt=1, description="relative permeability of the ferrofluid (chi = mu_r - 1)")
    magnets: list[MagnetSpec] = Field(default_factory=list)
    conductors: list[ConductorSpec] = Field(default_factory=list)
    coils: list[CoilSpec] = Field(default_factory=list)
    applied_H: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0], description="uniform applied H [A/m]")
    magnet_gap: float | None = Field(None, gt=0, description="if set, the magnets move together along z so that the "
                                     "highest one's top face is this far below the fluid's bottom (z = 0) [m]")
    solve: Literal["grouped", "direct"] = Field("grouped", description="voxel grouping (thesis Sec. 2.2.4) or every particle an element")
    voxel: float | None = Field(None, gt=0, description="voxel edge of the grouped solve [m] (default 2 x spacing)")
    min_particles: int = Field(1, ge=1, description="voxels with fewer particles are dropped")
    grouping: Literal["bin", "smooth"] = Field("bin", description="particles binned into voxels (the thesis's) or spread "
                                               "onto them by trilinear weights (continuous in the positions)")
    force: Literal["kelvin", "thesis"] = Field("kelvin", description="Kelvin density + surface traction, or the thesis's grad(M.H)")
    every: int = Field(1, ge=1, description="fluid steps per magnetic solve (the longest hold with resolve_displacement)")
    resolve_displacement: float = Field(0.0, ge=0, description="solve again once a fluid particle has moved this many "
                                        "spacings since the last solve (0: every `every` steps)")
    tolerance: float = Field(1e-8, gt=0, lt=1, description="GMRES relative residual")
    partial_near: float = Field(8.0, ge=6, le=20, description="the grouped solve's partly filled voxels: the exact "
                                "tensor for voxel pairs closer than this many voxels, the others through the voxel "
                                "lattice's FFT (7 nodes per axis); 8 keeps that product within 5e-7 of dense blocks, "
                                "6 within 5e-6 (docs/benchmarks.md)")
    formulation: Literal["potential", "body-force"] = Field(
        "potential", description="the force through the free-surface pressure of P - phi, or grad(phi) as a body force")

    @model_validator(mode="after")
    def _sources(self):
        if not (self.magnets or self.conductors or self.coils or any(self.applied_H)):
            raise ValueError("magnetics needs magnets, conductors, coils or applied_H")
        return self


class FluidRunSpec(_Strict):
    t_end: float = Field(gt=0, description="physical time to run [s]")
    dt: float | Literal["adaptive"] = "adaptive"
    cfl: float = Field(0.2, gt=0, le=1)
    dt_max: float = Field(1e-3, gt=0)
    output_every: float = Field(gt=0, description="output interval [s]")
    checkpoint_every: int = Field(200, ge=1, description="steps between checkpoints")
    pressure_tolerance: float = Field(1e-8, gt=0, lt=1)
    pressure_preconditioner: str = Field("ssor", pattern=r"^(jacobi|jacobi-f64|amg|amg:([2-9]|[1-9][0-9]+)|ssor|ssor:([1-9]|[1-9][0-9]|[1-9][0-9][0-9]|10[01][0-9]|102[0-4]))$",
                                         description="'jacobi' (f32-valued products refined in f64), 'jacobi-f64', 'amg', "
                                                     "'amg:K' (the hierarchy rebuilt every K >= 2 steps), 'ssor' or "
                                                     "'ssor:B' (block SSOR over 1 <= B <= 1024 row blocks, 2 by default)")

    @model_validator(mode="after")
    def _step_within_run(self):
        if self.dt != "adaptive" and self.dt > self.t_end:
            raise ValueError(f"dt = {self.dt} s is longer than t_end = {self.t_end} s: a fixed step must fit in the run")
        return self


# the geometry fields each scenario reads (the others would be ignored: refused instead)
_GEOMETRY = {
    "dam_break": {"column_width", "column_height", "tank_length", "tank_height", "channel_width"},
    "tank": {"tank_length", "channel_width", "depth"},
    "droplet": {"radius", "oscillation_rate"},
    "dome": {"container_radius", "depth", "wall_height"},
}


class FluidCase(_Strict):
    kind: Literal["fluid"] = "fluid"
    title: str = ""
    scenario: Literal["dam_break", "tank", "droplet", "dome"]
    fluid: FluidSpec
    geometry: GeometrySpec
    magnetics: FerrofluidSpec | None = None
    gravity: Vec3 = Field(default_factory=lambda: [0.0, 0.0, -9.81], description="[m/s^2]")
    run: FluidRunSpec
    base_dir: str | None = None

    @model_validator(mode="after")
    def _geometry_of_the_scenario(self):
        used = _GEOMETRY[self.scenario]
        given = [k for k, v in self.geometry.model_dump().items()
                 if k not in used and v is not None and not (k == "oscillation_rate" and v == 0.0)]
        if given:
            raise ValueError(f"geometry.{given[0]} is not used by scenario '{self.scenario}' "
                             f"(it takes {', '.join(sorted(used))})")
        return self

    @model_validator(mode="after")
    def _dome(self):
        if self.scenario != "dome":
            return self
        if self.magnetics is None:
            raise ValueError("scenario 'dome' needs the magnetics section")
        g, h = self.geometry, self.fluid.spacing
        if g.depth is not None:
            layers = g.depth / h
            if abs(layers - round(layers)) > 1e-6 or round(layers) < 2:
                raise ValueError(f"geometry.depth = {g.depth} must be a whole number (>= 2) of fluid.spacing = {h} m "
                                 f"(the layer is built of whole particle layers; got {layers:.4g})")
        return self


def _need(case: FluidCase, *names):
    for n in names:
        if getattr(case.geometry, n) is None:
            raise ValueError(f"invalid geometry.{n} = None: scenario '{case.scenario}' needs it [m]")


def build(case: FluidCase):
    """Fluid particles, wall particles and initial velocities of the case's scenario."""
    g, h = case.geometry, case.fluid.spacing
    layers = int(math.ceil(case.fluid.radius_factor))
    if case.scenario == "dam_break":
        _need(case, "column_width", "column_height", "tank_length", "tank_height", "channel_width")
        if g.column_width >= g.tank_length or g.column_height >= g.tank_height:
            raise ValueError("invalid geometry: the column must fit in the tank (column_width < tank_length, "
                             "column_height < tank_height)")
        x = fl.fluid_block((0, 0, 0), (g.column_width, g.channel_width, g.column_height), h)
        w = fl.box_walls((0, 0, 0), (g.tank_length, g.channel_width, g.tank_height), h, layers=layers)
        v = np.zeros_like(x)
    elif case.scenario == "tank":
        _need(case, "tank_length", "channel_width", "depth")
        x = fl.fluid_block((0, 0, 0), (g.tank_length, g.channel_width, g.depth), h)
        w = fl.box_walls((0, 0, 0), (g.tank_length, g.channel_width, g.depth), h, layers=layers)
        v = np.zeros_like(x)
    elif case.scenario == "dome":
        _need(case, "container_radius", "depth")
        wall = g.wall_height if g.wall_height is not None else 3.0 * g.depth
        if wall <= g.depth:
            raise ValueError(f"invalid geometry.wall_height = {wall}: must exceed depth = {g.depth} m")

        x = fl.cylinder_fluid((0, 0, 0), g.container_radius, g.depth, h)
        w = fl.cylinder_walls((0, 0, 0), g.container_radius, wall, h, layers=layers)
        v = np.zeros_like(x)
    else:
        _need(case, "radius")
        x = fl.droplet(g.radius, h)
        w = None
        v = g.oscillation_rate * np.stack([-x[:, 0], -x[:, 1], 2 * x[:, 2]], axis=1)
    for name, n in (("fluid particles", len(x)), ("wall particles", 0 if w is None else len(w))):
        if n > 5_000_000:
            raise ValueError(f"invalid fluid.spacing = {h}: {n} {name}, more than 5e6")
    if len(x) < 8:
        raise ValueError(f"invalid fluid.spacing = {h}: only {len(x)} fluid particles")
    return x, w, v


def _magnet_shift(m: FerrofluidSpec) -> float:
    """How far ``magnet_gap`` moves the magnets along z (0 without it)."""
    if m.magnet_gap is None:
        return 0.0
    if not m.magnets:
        raise ValueError("invalid magnetics.magnet_gap: no magnets to place")
    return -m.magnet_gap - max(s.center[2] + s.size[2] / 2 for s in m.magnets)


def magnet_sources(case: FluidCase) -> list:
    """The sources of the case's magnetics section, the magnets moved by ``magnet_gap`` if set."""
    from .fieldcase import sources_from_specs
    m = case.magnetics
    return sources_from_specs(m.magnets, m.conductors, m.coils, dz=_magnet_shift(m))


def check_magnets_clear(case: FluidCase, x: np.ndarray) -> None:
    """Refuses, before any work, a magnet whose box overlaps the fluid's particles (each a cube
    of side = spacing), naming it; the method of moments needs the two apart."""
    m = case.magnetics
    if m is None or not m.magnets or len(x) == 0:
        return
    shift = _magnet_shift(m)
    h = case.fluid.spacing
    for i, mg in enumerate(m.magnets):
        c = np.array(mg.center, float) + [0.0, 0.0, shift]
        half = np.array(mg.size, float) / 2 + h / 2
        inside = np.all(np.abs(x - c) < half * (1 - 1e-12), axis=1)
        if inside.any():
            where = "" if m.magnet_gap is None else f" (moved by magnet_gap = {m.magnet_gap} m)"
            raise ValueError(f"invalid magnetics.magnets.{i} ('{mg.name}'): centre {list(c)}{where}, size {mg.size} "
                             f"overlaps {int(inside.sum())} fluid particles: a magnet must lie outside the fluid")


def _ferrofluid(case: FluidCase) -> fl.FerrofluidMagnetics | None:
    m = case.magnetics
    if m is None:
        return None
    voxel = m.voxel if m.voxel is not None else 2.0 * case.fluid.spacing
    if m.solve == "grouped" and voxel < case.fluid.spacing:
        raise ValueError(f"invalid magnetics.voxel = {voxel}: at least fluid.spacing = {case.fluid.spacing} m")
    return fl.FerrofluidMagnetics(magnet_sources(case), applied_H=m.applied_H, chi=m.mu_r - 1.0, solve=m.solve,
                                  voxel=voxel if m.solve == "grouped" else None, min_particles=m.min_particles,
                                  force=m.force, every=m.every, tolerance=m.tolerance, formulation=m.formulation,
                                  resolve_displacement=m.resolve_displacement, grouping=m.grouping,
                                  partial_cells=PartialCells(stencil=7, near=m.partial_near))


def _simulation(case: FluidCase, x, w, v) -> fl.FluidSimulation:
    f, r = case.fluid, case.run
    if f.wall_law != "none" and (w is None or len(w) == 0):
        raise ValueError(f"invalid fluid.wall_law = {f.wall_law!r}: this scenario has no walls; allowed: 'none'")
    return fl.FluidSimulation(x, w, spacing=f.spacing, density=f.density, viscosity=f.viscosity,
                              surface_tension=f.surface_tension, gravity=case.gravity, velocities=v,
                              radius_factor=f.radius_factor, collision_distance=f.collision_distance,
                              collision_restitution=f.collision_restitution, stencil_reuse=f.stencil_reuse, smagorinsky=f.smagorinsky, dt=r.dt, cfl=r.cfl, dt_max=r.dt_max,
                              pressure_tolerance=r.pressure_tolerance, pressure_preconditioner=r.pressure_preconditioner,
                              wall_law=None if f.wall_law == "none" else w.wall_law(f.wall_law),
                              magnetics=_ferrofluid(case))


def center_height(x, depth: float, spacing: float) -> float:
    """Rise [m] of the free surface at the axis above its initial level: the top of the
    highest particle within 1.5 spacings of the axis, less the initial top (``depth``); both
    particle tops are half a spacing above the centres."""
    r = np.hypot(x[:, 0], x[:, 1])
    near = r < 1.5 * spacing
    if not near.any():
        return float("nan")
    return float(x[near, 2].max() + 0.5 * spacing - depth)


def _observe(case: FluidCase, sim: fl.FluidSimulation) -> dict:
    x, p = sim.positions, sim.pressure
    row = {"time_s": sim.time, "kinetic_energy_J": sim.kinetic_energy(),
           "max_speed_m_per_s": float(np.linalg.norm(sim.velocities, axis=1).max()),
           "pressure_iterations": sim.last_report().get("pressure_iterations", 0)}
    g = case.geometry
    if case.scenario == "dam_break":
        from .validation.fluid import surge_front
        front = surge_front(x, case.fluid.spacing)
        a = g.column_width
        row.update({"front_x_m": front, "T": sim.time * math.sqrt(2 * abs(case.gravity[2]) / a), "Z": front / a})
    elif case.scenario == "tank":
        exact = case.fluid.density * abs(case.gravity[2]) * (g.depth - x[:, 2])
        row["max_pressure_error_Pa"] = float(np.abs(p - exact).max()) if sim.step > 0 else 0.0
    elif case.scenario == "dome":
        h = case.fluid.spacing
        row["center_height_m"] = center_height(x, g.depth, h)
        r = np.hypot(x[:, 0], x[:, 1])
        rim = r > g.container_radius - 3 * h
        # the free-surface level at the wall: the mean top of the upward-facing surface
        # particles within three spacings of it
        srf = (sim.surface & rim & (x[:, 2] > 0.5 * g.depth)) if sim.step > 0 else (rim & (x[:, 2] > g.depth - h))
        row["wall_level_change_m"] = float(x[srf, 2].mean() + 0.5 * h - g.depth) if srf.any() else float("nan")
        row["max_force_density_N_per_m3"] = float(np.linalg.norm(sim.magnetic_force, axis=1).max())
        st = sim.magnetic_stats()
        row["magnetic_iterations"] = int(st.get("iterations", 0))
    else:
        c = x - x.mean(axis=0)
        row["deformation_m2"] = float((c[:, 2] ** 2).mean() - 0.5 * ((c[:, 0] ** 2).mean() + (c[:, 1] ** 2).mean()))
        inner = ~sim.surface
        row["interior_pressure_Pa"] = float(p[inner].mean()) if sim.step > 0 and inner.any() else 0.0
    return row


def _plots(case: FluidCase, out: Path, rows: list[dict]) -> list[Path]:
    from .plot import line_plot
    t = np.array([r["time_s"] for r in rows])
    files = []
    if case.scenario == "dam_break":
        from .validation.fluid import MARTIN_MOYCE_T, MARTIN_MOYCE_Z
        T = np.array([r["T"] for r in rows])
        Z = np.array([r["Z"] for r in rows])
        keep = MARTIN_MOYCE_T <= T.max() + 0.5
        files.append(line_plot(out / "front.png", T, {"ferrox (WLSM)": Z}, "Z = x_front / a",
                               "Dam break: surge front",
                               reference={"Martin & Moyce 1952": (MARTIN_MOYCE_T[keep], MARTIN_MOYCE_Z[keep])},
                               xlabel="T = t sqrt(2 g / a)"))
    elif case.scenario == "tank":
        files.append(line_plot(out / "tank.png", t, {"max pressure error": np.array([r["max_pressure_error_Pa"] for r in rows])},
                               "[Pa]", "Tank at rest", xlabel="t [s]"))
    elif case.scenario == "dome":
        ref = {"thesis Sec. 3.2: 4.5 mm at 0.05 s": (np.array([0.05e3]), np.array([4.5]))}
        files.append(line_plot(out / "center_height.png", t * 1e3,
                               {f"ferrox ({case.magnetics.force})": np.array([r["center_height_m"] for r in rows]) * 1e3},
                               "centre height [mm]", "Ferrofluid dome: rise at the axis (thesis Fig. 3.3)",
                               reference=ref, xlabel="t [ms]"))
    else:
        files.append(line_plot(out / "droplet.png", t * 1e3, {"deformation": np.array([r["deformation_m2"] for r in rows])},
                               "<z^2> - (<x^2> + <y^2>)/2 [m^2]", "Droplet", xlabel="t [ms]"))
    return files


def _vtu(out: Path, sim: fl.FluidSimulation, k: int) -> str:
    name = f"fluid_{k:05d}.vtu"
    data = {"pressure_Pa": sim.pressure, "velocity_m_per_s": sim.velocities, "surface": sim.surface.astype(np.float64)}
    if sim.magnetics is not None:
        data["magnetization_A_per_m"] = sim.magnetization
        data["magnetic_force_density_N_per_m3"] = sim.magnetic_force
    write_points_vtp(out / name, sim.positions, data)
    return name


def section_image(path: Path, case: FluidCase, sim: fl.FluidSimulation, title: str) -> Path:
    """A vertical cross-section through the axis (particles within half a spacing of y = 0):
    pressure and speed, the vertical scale stretched."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    x, h = sim.positions, case.fluid.spacing
    sel = np.abs(x[:, 1]) < 0.5 * h + 1e-12
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for ax, (val, label) in zip(axes, ((sim.pressure[sel], "pressure [Pa]"),
                                       (np.linalg.norm(sim.velocities[sel], axis=1) * 1e3, "speed [mm/s]"))):
        sc = ax.scatter(x[sel, 0] * 1e3, x[sel, 2] * 1e3, c=val, s=4, cmap="viridis")
        fig.colorbar(sc, ax=ax, label=label)
        ax.set_ylabel("z [mm]")
        ax.set_aspect(2.0)
    axes[-1].set_xlabel("x [mm]")
    axes[0].set_title(title)
    fig.tight_layout()
    from .plot import _save
    return _save(fig, path)


#: The longest a long run goes without a progress line [s].
PROGRESS_SECONDS = 20.0


def run_fluid_case(case: FluidCase, out: str | Path, echo=print, progress=True, resume=False,
                   stop_after: int | None = None) -> dict:
    """Runs a fluid case into ``out`` (continuing from ``out/checkpoint.npz`` with ``resume``,
    bit for bit). ``stop_after`` (tests) stops after that many steps once a checkpoint is
    written. SIGINT or SIGTERM stops the run at its next step boundary with a checkpoint
    written there (:class:`ferrox.interrupt.RunInterrupted`)."""
    with StopRequest() as stop:
        return _run_fluid_case(case, out, echo, progress, resume, stop_after, stop)


def _run_fluid_case(case: FluidCase, out: str | Path, echo, progress, resume, stop_after, stop) -> dict:
    out = Path(out)
    # everything the case implies is built and checked before the run folder is made
    x, w, v = build(case)
    check_magnets_clear(case, x)
    sim = _simulation(case, x, w, v)
    out.mkdir(parents=True, exist_ok=True)
    lines = (out / "log.txt").read_text().splitlines() if resume and (out / "log.txt").exists() else []

    def log(msg):
        lines.append(msg)
        echo(msg)
        write_text(out / "log.txt", "\n".join(lines) + "\n")

    ck = out / "checkpoint.npz"
    t0 = time.perf_counter()
    if resume:
        if not ck.exists():
            raise ValueError(f"invalid run folder {out}: no checkpoint.npz to resume from")
        from .io.checkpoint import load_meta
        load_meta(ck, ("rows", "pvd", "k_out"))  # a readable file of another kind of run is refused by name
        meta = sim.load_checkpoint(ck)
        rows, pvd, k_out = meta["rows"], [tuple(p) for p in meta["pvd"]], meta["k_out"]
        log(f"resuming at step {sim.step}, t = {sim.time:.6g} s")
    else:
        write_text(out / "case.resolved.toml", tomli_w.dumps(case.model_dump(exclude_none=True, exclude={"base_dir"})))
        log(f"ferrox fluid case: {case.title or case.scenario}: {len(x)} fluid particles, "
            f"{0 if w is None else len(w)} wall particles, spacing {case.fluid.spacing:g} m")
        rows, pvd, k_out = [_observe(case, sim)], [], 0
        pvd.append((sim.time, _vtu(out, sim, k_out)))
    r = case.run
    step0, time0 = sim.step, sim.time
    since_ck = 0

    def checkpoint():
        sim.save_checkpoint(ck, {"rows": rows, "pvd": pvd, "k_out": k_out})

    def stopped_on_request():
        # (called after a checkpoint) a stop asked for by SIGINT / SIGTERM: say so and stop
        if stop:
            log(f"stopped on {signal.Signals(stop.signum).name} at step {sim.step}, t = {sim.time:.6g} s "
                f"(checkpoint written; `ferrox resume {out}` continues)")
            raise RunInterrupted(sim.step, ck, stop.signum)

    status, cause = "complete", ""
    # a progress line at least every PROGRESS_SECONDS of wall time: the steps run in chunks
    # sized from the measured time per step (a run's result does not depend on the chunks)
    chunk, last_echo = 1, time.perf_counter()

    def show_progress():
        el = time.perf_counter() - t0
        rate = el / max(sim.time - time0, 1e-300)  # wall seconds per simulated second
        echo(f"  t = {sim.time:.5g} / {r.t_end:g} s, step {sim.step}, {el:.0f} s, "
             f"ETA {max(r.t_end - sim.time, 0.0) * rate:.0f} s")

    while sim.time < r.t_end * (1 - 1e-12):
        target = min(r.t_end, (math.floor(sim.time / r.output_every + 1e-9) + 1) * r.output_every)
        while sim.time < target * (1 - 1e-12):
            before = sim.step
            try:
                t_chunk = time.perf_counter()
                sim.run(steps=min(r.checkpoint_every - since_ck, chunk) if progress else r.checkpoint_every - since_ck,
                        until=target)
                if progress:
                    per_step = (time.perf_counter() - t_chunk) / max(sim.step - before, 1)
                    chunk = max(1, int(PROGRESS_SECONDS / 2 / max(per_step, 1e-9)))
                    if time.perf_counter() - last_echo >= PROGRESS_SECONDS and sim.time < target * (1 - 1e-12):
                        show_progress()
                        last_echo = time.perf_counter()
            except fl.SolverError as e:
                # the simulation holds its last good state: keep it on disk, then report
                checkpoint()
                cause = str(e)
                log(f"stopped at t = {sim.time:.6g} s (step {sim.step}): {cause}")
                status = "stopped"
                break
            since_ck += sim.step - before
            due = since_ck >= r.checkpoint_every or (stop_after is not None and sim.step - step0 >= stop_after) or stop
            # a checkpoint at the end of an interval waits for that interval's outputs (a
            # resumed run starts the next interval)
            if due and sim.time < target * (1 - 1e-12):
                checkpoint()
                since_ck = 0
                if stop_after is not None and sim.step - step0 >= stop_after:
                    log(f"stopped after {sim.step - step0} steps (checkpoint written)")
                    return {"status": "interrupted"}
                stopped_on_request()
        if status == "stopped":
            break
        k_out += 1
        rows.append(_observe(case, sim))
        pvd.append((sim.time, _vtu(out, sim, k_out)))
        if case.scenario == "dome":
            # cross-sections at a quarter, half, three quarters and the end of the run
            q = math.floor(4 * sim.time / r.t_end + 1e-9)
            q_prev = math.floor(4 * rows[-2]["time_s"] / r.t_end + 1e-9)
            if q > q_prev:
                section_image(out / f"section_{sim.time * 1e3:07.2f}ms.png", case, sim,
                              f"Cross-section y = 0 at t = {sim.time * 1e3:.1f} ms")
        if since_ck >= r.checkpoint_every or (stop_after is not None and sim.step - step0 >= stop_after) or stop:
            if sim.time < r.t_end * (1 - 1e-12):
                checkpoint()
                since_ck = 0
                if stop_after is not None and sim.step - step0 >= stop_after:
                    log(f"stopped after {sim.step - step0} steps (checkpoint written)")
                    return {"status": "interrupted"}
                stopped_on_request()
        if progress:
            show_progress()
            last_echo = time.perf_counter()
    write_csv(out / "series.csv", {k: np.array([row[k] for row in rows]) for k in rows[0]})
    write_text(out / "fluid.pvd", '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n<Collection>\n'
               + "".join(f'<DataSet timestep="{t:.9g}" file="{f}"/>\n' for t, f in pvd) + "</Collection>\n</VTKFile>\n")
    files = _plots(case, out, rows)
    summary = {"title": case.title, "scenario": case.scenario, "status": status, "steps": sim.step,
               "final_time_s": sim.time, "timings_s": sim.timings(), "last_step": sim.last_report(),
               "files": [str(f.name) for f in files]}
    if sim.magnetics is not None:
        summary["magnetics"] = sim.magnetic_stats()
    if case.scenario == "dam_break":
        from .validation.fluid import MARTIN_MOYCE_T, MARTIN_MOYCE_Z
        T = np.array([row["T"] for row in rows])
        Z = np.array([row["Z"] for row in rows])
        sel = (MARTIN_MOYCE_T <= T.max()) & (MARTIN_MOYCE_Z < case.geometry.tank_length / case.geometry.column_width - 0.1)
        if sel.any():
            summary["front_rel_error_vs_martin_moyce"] = dict(zip(
                [f"T={t:g}" for t in MARTIN_MOYCE_T[sel]], (np.interp(MARTIN_MOYCE_T[sel], T, Z) / MARTIN_MOYCE_Z[sel] - 1).tolist()))
    write_text(out / "summary.json", json.dumps(summary, indent=2))
    if status == "complete" and ck.exists():
        ck.unlink()
    log(f"{status} in {time.perf_counter() - t0:.1f} s: {out.resolve()}")
    if status == "stopped":
        from . import SolverError
        raise SolverError(f"at t = {sim.time:.6g} s: {cause}; outputs up to then are in {out} "
                          f"(last good state in {ck.name})")
    return summary
