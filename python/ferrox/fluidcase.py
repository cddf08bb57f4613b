"""Fluid cases (``ferrox run CASE.toml`` with ``kind = "fluid"``): the WLSM solver on one of
the validation scenarios, into a run folder.

Scenarios: ``dam_break`` (a column ``column_width`` a wide and ``column_height`` tall against
the left wall of a tank, 3-D, a channel ``channel_width`` wide between side walls; the surge
front against Martin & Moyce 1952), ``tank`` (a tank at rest: hydrostatic pressure),
``droplet`` (a free droplet without gravity; static, or oscillating in its n = 2 mode when
``oscillation_rate`` > 0: Laplace pressure and Lamb's period).

The run folder holds ``case.resolved.toml``, ``log.txt``, ``series.csv`` (``time_s`` and the
scenario's observables, e.g. ``front_x_m`` for the dam break), ``fluid_*.vtu`` + ``fluid.pvd``
(VTK series: pressure, velocity, free-surface flag), plots (PNG) and ``summary.json``; long runs
write ``checkpoint.npz`` every ``run.checkpoint_every`` steps (atomically) and continue from it
with ``ferrox resume RUN_DIR``. A run that goes unstable stops with its message, keeping the
last good state in ``checkpoint.npz``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Literal

import numpy as np
import tomli_w
from pydantic import Field

from . import fluid as fl
from .config import Vec3, _Strict  # noqa: F401
from .io import write_csv, write_points_vtp, write_text


class FluidSpec(_Strict):
    density: float = Field(1000.0, gt=0, description="[kg/m^3]")
    viscosity: float = Field(1e-3, ge=0, description="dynamic viscosity [Pa s]")
    surface_tension: float = Field(0.0, ge=0, description="[N/m]")
    spacing: float = Field(gt=0, description="initial particle spacing h [m]")
    radius_factor: float = Field(2.6, ge=2.0, le=5.0, description="influence radius R / h")


class GeometrySpec(_Strict):
    column_width: float | None = Field(None, gt=0, description="dam break: column width a [m]")
    column_height: float | None = Field(None, gt=0, description="dam break: column height [m]")
    tank_length: float | None = Field(None, gt=0, description="dam break / tank: tank length along x [m]")
    tank_height: float | None = Field(None, gt=0, description="dam break: wall height [m]")
    channel_width: float | None = Field(None, gt=0, description="dam break / tank: width along y [m]")
    depth: float | None = Field(None, gt=0, description="tank: fluid depth [m]")
    radius: float | None = Field(None, gt=0, description="droplet: radius [m]")
    oscillation_rate: float = Field(0.0, ge=0, description="droplet: n = 2 mode started by u = rate (-x, -y, 2z) [1/s]")


class FluidRunSpec(_Strict):
    t_end: float = Field(gt=0, description="physical time to run [s]")
    dt: float | Literal["adaptive"] = "adaptive"
    cfl: float = Field(0.2, gt=0, le=1)
    dt_max: float = Field(1e-3, gt=0)
    output_every: float = Field(gt=0, description="output interval [s]")
    checkpoint_every: int = Field(200, ge=1, description="steps between checkpoints")
    pressure_tolerance: float = Field(1e-8, gt=0, lt=1)


class FluidCase(_Strict):
    kind: Literal["fluid"] = "fluid"
    title: str = ""
    scenario: Literal["dam_break", "tank", "droplet"]
    fluid: FluidSpec
    geometry: GeometrySpec
    gravity: Vec3 = (0.0, 0.0, -9.81)
    run: FluidRunSpec
    base_dir: str | None = None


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


def _simulation(case: FluidCase, x, w, v) -> fl.FluidSimulation:
    f, r = case.fluid, case.run
    return fl.FluidSimulation(x, w, spacing=f.spacing, density=f.density, viscosity=f.viscosity,
                              surface_tension=f.surface_tension, gravity=case.gravity, velocities=v,
                              radius_factor=f.radius_factor, dt=r.dt, cfl=r.cfl, dt_max=r.dt_max,
                              pressure_tolerance=r.pressure_tolerance)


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
    else:
        files.append(line_plot(out / "droplet.png", t * 1e3, {"deformation": np.array([r["deformation_m2"] for r in rows])},
                               "<z^2> - (<x^2> + <y^2>)/2 [m^2]", "Droplet", xlabel="t [ms]"))
    return files


def _vtu(out: Path, sim: fl.FluidSimulation, k: int) -> str:
    name = f"fluid_{k:05d}.vtu"
    write_points_vtp(out / name, sim.positions, {"pressure_Pa": sim.pressure, "velocity_m_per_s": sim.velocities,
                                                 "surface": sim.surface.astype(np.float64)})
    return name


def run_fluid_case(case: FluidCase, out: str | Path, echo=print, progress=True, resume=False,
                   stop_after: int | None = None) -> dict:
    """Runs a fluid case into ``out`` (continuing from ``out/checkpoint.npz`` with ``resume``,
    bit for bit). ``stop_after`` (tests) stops after that many steps once a checkpoint is
    written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines = (out / "log.txt").read_text().splitlines() if resume and (out / "log.txt").exists() else []

    def log(msg):
        lines.append(msg)
        echo(msg)
        write_text(out / "log.txt", "\n".join(lines) + "\n")

    x, w, v = build(case)
    sim = _simulation(case, x, w, v)
    ck = out / "checkpoint.npz"
    t0 = time.perf_counter()
    if resume:
        if not ck.exists():
            raise ValueError(f"invalid run folder {out}: no checkpoint.npz to resume from")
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

    status, cause = "complete", ""
    while sim.time < r.t_end * (1 - 1e-12):
        target = min(r.t_end, (math.floor(sim.time / r.output_every + 1e-9) + 1) * r.output_every)
        while sim.time < target * (1 - 1e-12):
            before = sim.step
            try:
                sim.run(steps=r.checkpoint_every - since_ck, until=target)
            except fl.SolverError as e:
                # the simulation holds its last good state: keep it on disk, then report
                checkpoint()
                cause = str(e)
                log(f"stopped at t = {sim.time:.6g} s (step {sim.step}): {cause}")
                status = "stopped"
                break
            since_ck += sim.step - before
            due = since_ck >= r.checkpoint_every or (stop_after is not None and sim.step - step0 >= stop_after)
            # a checkpoint at the end of an interval waits for that interval's outputs (a
            # resumed run starts the next interval)
            if due and sim.time < target * (1 - 1e-12):
                checkpoint()
                since_ck = 0
                if stop_after is not None and sim.step - step0 >= stop_after:
                    log(f"stopped after {sim.step - step0} steps (checkpoint written)")
                    return {"status": "interrupted"}
        if status == "stopped":
            break
        k_out += 1
        rows.append(_observe(case, sim))
        pvd.append((sim.time, _vtu(out, sim, k_out)))
        if since_ck >= r.checkpoint_every or (stop_after is not None and sim.step - step0 >= stop_after):
            if sim.time < r.t_end * (1 - 1e-12):
                checkpoint()
                since_ck = 0
                if stop_after is not None and sim.step - step0 >= stop_after:
                    log(f"stopped after {sim.step - step0} steps (checkpoint written)")
                    return {"status": "interrupted"}
        if progress:
            el = time.perf_counter() - t0
            rate = el / max(sim.time - time0, 1e-300)  # wall seconds per simulated second
            echo(f"  t = {sim.time:.5g} / {r.t_end:g} s, step {sim.step}, {el:.0f} s, "
                 f"ETA {max(r.t_end - sim.time, 0.0) * rate:.0f} s")
    write_csv(out / "series.csv", {k: np.array([row[k] for row in rows]) for k in rows[0]})
    write_text(out / "fluid.pvd", '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n<Collection>\n'
               + "".join(f'<DataSet timestep="{t:.9g}" file="{f}"/>\n' for t, f in pvd) + "</Collection>\n</VTKFile>\n")
    files = _plots(case, out, rows)
    summary = {"title": case.title, "scenario": case.scenario, "status": status, "steps": sim.step,
               "final_time_s": sim.time, "timings_s": sim.timings(), "last_step": sim.last_report(),
               "files": [str(f.name) for f in files]}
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
