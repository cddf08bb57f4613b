"""Magnetic powder cases (``ferrox run CASE.toml`` with ``kind = "powder"``): a DEM bed
prepared by random insertion, free fall and optional compression, then run with the method of
moments for the magnetic forces and torques (thesis Ch. 4).

A run folder holds: ``case.resolved.toml``, ``log.txt``, ``bed.npz`` (the prepared bed),
``series.csv`` (observables over time, columns with units), ``particles_*.vtu`` + ``particles.pvd``
(a VTK series for ParaView: radius, velocity, polarization), ``top_*.png`` / ``side_*.png`` views,
plots of the series, the surface map (``surface_Bz.csv`` / ``.png``) when asked for, and
``summary.json``. Every file is written atomically.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import tomli_w
from pydantic import Field, model_validator

from . import dem
from . import magnetics as mg
from .config import GridShape, MagnetSpec, Size3, Vec3, _Strict  # noqa: F401
from .interrupt import RunInterrupted, StopRequest
from .io import write_csv, write_points_vtp, write_text

MU0 = mg.MU0


class ParticlesSpec(_Strict):
    count: int = Field(ge=1, le=10_000_000, description="number of spheres")
    diameter: float = Field(gt=0, description="sphere diameter [m]")
    density: float = Field(gt=0, description="[kg/m^3]")
    seed: int = Field(1, ge=0, description="seed of the random insertion and orientations")


class ContactSpec(_Strict):
    k: float = Field(gt=0, description="normal spring stiffness [N/m]")
    restitution: float = Field(gt=0, le=1, description="coefficient of restitution")
    friction: float = Field(ge=0, description="Coulomb friction coefficient")
    k_tangential: float | None = Field(None, gt=0, description="tangential stiffness [N/m] (default k)")
    tangential_damping_ratio: float = Field(1.0, ge=0, description="tangential / normal dashpot")


class ContainerSpec(_Strict):
    shape: Literal["cylinder", "box"] = "cylinder"
    radius: float | None = Field(None, gt=0, description="cylinder radius [m], axis z through the origin")
    size: list[float] | None = Field(None, min_length=2, max_length=2, description="box footprint [lx, ly] [m], from the origin")
    height: float = Field(gt=0, description="height of the walls / of the insertion region [m]; the floor is z = 0")

    @model_validator(mode="after")
    def _dims(self):
        if self.shape == "cylinder" and self.radius is None:
            raise ValueError("a cylinder container needs radius")
        if self.shape == "box" and (self.size is None or min(self.size) <= 0):
            raise ValueError("a box container needs size = [lx, ly] > 0")
        if self.shape == "box" and self.radius is not None:
            raise ValueError(f"radius = {self.radius} is for a cylinder container (shape = 'box' takes size)")
        if self.shape == "cylinder" and self.size is not None:
            raise ValueError(f"size = {self.size} is for a box container (shape = 'cylinder' takes radius)")
        return self


class BedSpec(_Strict):
    dt: float | None = Field(None, gt=0, description="time step while preparing the bed [s] (default run.dt)")
    settle_max_steps: int = Field(400_000, ge=1)
    settle_kinetic_energy: float = Field(1e-13, gt=0, description="settled below this kinetic energy per particle [J]")
    compress_force: float = Field(0.0, ge=0, description="lower a lid on the bed until it first pushes back with this force [N] "
                                "(0: no compression; see compress_hold)")
    compress_speed: float = Field(0.05, gt=0, description="lid speed [m/s]")
    compress_hold: bool = Field(False, description="after the lid's first push reaches compress_force, keep that "
                                "force on it as a load (a piston) until the bed is at rest under it; without, the "
                                "lid stops there and the bed settles under the stopped lid, its push relaxing")

    @model_validator(mode="after")
    def _hold_needs_a_force(self):
        if self.compress_hold and self.compress_force == 0:
            raise ValueError("compress_hold = true needs compress_force > 0 (no compression is asked)")
        return self


class MagnetizationSpec(_Strict):
    kind: Literal["soft", "permanent"]
    chi: float | None = Field(None, gt=0, description="susceptibility of soft particles")
    polarization: float | None = Field(None, gt=0, description="|J| of permanent particles [T]")
    orientation: Literal["random", "aligned"] = Field("random", description="initial direction of permanent particles")
    gradient: Literal["analytic", "six-point"] = "analytic"
    gradient_delta: float = Field(0.1, gt=0, lt=1, description="six-point offsets [radii]")
    resolve_displacement: float = Field(0.02, ge=0, description="re-solve soft M after this displacement [radii] (0: every step)")
    saturation: float | None = Field(None, gt=0, description="saturation polarization J_s of soft particles [T] (none: linear)")
    saturation_mode: Literal["secant", "clamp"] = Field("secant", description="self-consistent secant iteration, or a cap on |J| after a linear solve")

    @model_validator(mode="after")
    def _strength(self):
        if self.kind == "soft" and self.chi is None:
            raise ValueError("soft particles need chi")
        if self.kind == "permanent" and self.polarization is None:
            raise ValueError("permanent particles need polarization [T]")
        if self.kind == "permanent" and (self.chi is not None or self.saturation is not None):
            raise ValueError("chi and saturation are for soft particles (kind = 'permanent' takes polarization)")
        if self.kind == "soft" and self.polarization is not None:
            raise ValueError(f"polarization = {self.polarization} is for permanent particles (kind = 'soft' takes chi)")
        return self


class RunSpec(_Strict):
    dt: float = Field(gt=0, description="[s]")
    steps: int = Field(ge=1)
    output_every: int = Field(500, ge=1, description="steps between series rows and VTK snapshots")
    checkpoint_every: int = Field(1000, ge=1, description="steps between checkpoints (checkpoint.npz, for `ferrox resume`)")
    views_at: list[float] = Field(default_factory=list, description="times [s] of top/side PNG views (default: 4 evenly)")
    fix_positions: bool = Field(False, description="hold every position (rotation stays free), as in a compacted die")
    lid_at_magnet: bool = Field(True, description="a plane wall at the lowest magnet's lower face (balls stop there)")

    @model_validator(mode="after")
    def _views_in_run(self):
        bad = [t for t in self.views_at if t < 0]
        if bad:
            raise ValueError(f"views_at = {self.views_at}: the times {bad} are negative (a run starts at 0 s)")
        return self


class SweepSpec(_Strict):
    friction: list[Annotated[float, Field(ge=0)]] = Field(min_length=1, description="friction values (>= 0), one run each on the same bed")


class SurfaceMapSpec(_Strict):
    height_above: float = Field(gt=0, description="plane height above the top of the bed [m]")
    shape: GridShape = Field(default_factory=lambda: [41, 41], description="points along x and y")


class PowderCase(_Strict):
    """A magnetic powder case for ``ferrox run``."""
    kind: Literal["powder"]
    base_dir: str = "."
    title: str = ""
    particles: ParticlesSpec
    contact: ContactSpec
    container: ContainerSpec
    bed: BedSpec = Field(default_factory=BedSpec)
    magnets: list[MagnetSpec] = Field(default_factory=list)
    magnet_gap: float | None = Field(None, gt=0, description="if set, the magnets move together along z so that the "
                                     "lowest one's lower face is this far above the top of the prepared bed [m]")
    applied_B: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0], description="uniform applied field mu0 H [T]")
    magnetization: MagnetizationSpec
    gravity: Vec3 = Field(default_factory=lambda: [0.0, 0.0, -9.81], description="[m/s^2]")
    run: RunSpec
    sweep: SweepSpec | None = None
    surface_map: SurfaceMapSpec | None = None

    @model_validator(mode="after")
    def _spheres_fit(self):
        d, ct = self.particles.diameter, self.container
        room = {"container.height": ct.height}
        if ct.shape == "cylinder":
            room["2 x container.radius"] = 2 * ct.radius
        else:
            room["container.size[0]"], room["container.size[1]"] = ct.size
        for name, v in room.items():
            if d >= v:
                raise ValueError(f"particles.diameter = {d} m does not fit the container: it must be below {name} = {v} m")
        if self.magnet_gap is not None and not self.magnets:
            raise ValueError(f"magnet_gap = {self.magnet_gap} m places magnets, but the case has none")
        return self


# ---------------------------------------------------------------------------------------------

def _contact(c: ContactSpec, friction=None) -> dem.LinearSpringDashpot:
    return dem.LinearSpringDashpot(k=c.k, restitution=c.restitution, friction=c.friction if friction is None else friction,
                                   k_tangential=c.k_tangential, tangential_damping_ratio=c.tangential_damping_ratio)


def _container_walls(ct: ContainerSpec, top: float):
    floor = dem.PlaneWall((0, 0, 0), (0, 0, 1))
    if ct.shape == "cylinder":
        return [floor, dem.CylinderWall(ct.radius)]
    lx, ly = ct.size
    return [floor, dem.PlaneWall((0, 0, 0), (1, 0, 0)), dem.PlaneWall((lx, 0, 0), (-1, 0, 0)),
            dem.PlaneWall((0, 0, 0), (0, 1, 0)), dem.PlaneWall((0, ly, 0), (0, -1, 0))]


def _magnets(case: PowderCase):
    return [mg.CuboidMagnet(m.center, m.size, m.polarization, remanence=m.remanence, coercivity=m.coercivity,
                            direction=m.direction, name=m.name) for m in case.magnets]


def prepare_bed(case: PowderCase, log) -> np.ndarray:
    """Random insertion, free fall until settled, optional compression by a lid."""
    p, ct = case.particles, case.container
    r = p.diameter / 2
    if ct.shape == "cylinder":
        x = dem.random_bed(p.count, r, "cylinder", (0, 0, ct.radius, 0, ct.height), seed=p.seed)
    else:
        x = dem.random_bed(p.count, r, "box", ((0, 0, 0), (ct.size[0], ct.size[1], ct.height)), seed=p.seed)
    dt = case.bed.dt or case.run.dt
    walls = _container_walls(ct, ct.height)
    sim = dem.DEMSimulation(dem.Spheres(x, r, p.density), _contact(case.contact), walls=walls,
                            gravity=case.gravity, dt=dt)
    t = time.perf_counter()
    steps = sim.settle(case.bed.settle_max_steps, case.bed.settle_kinetic_energy)
    log(f"bed: {p.count} spheres settled in {steps} steps ({sim.time:.4f} s simulated, {time.perf_counter() - t:.1f} s)")
    if case.bed.compress_force > 0:
        # a lid just above the settled bed, pressed down until the bed pushes back with the force
        top = float(sim.positions[:, 2].max() + r)
        lid = len(walls)
        sim = dem.DEMSimulation(dem.Spheres(sim.positions, r, p.density), _contact(case.contact),
                                walls=walls + [dem.PlaneWall((0, 0, top + 0.01 * r), (0, 0, -1))],
                                gravity=case.gravity, dt=dt)
        k = sim.compress(lid, case.bed.compress_speed, case.bed.compress_force, max_steps=2_000_000)
        if case.bed.compress_hold:
            k += sim.press(lid, case.bed.compress_force, case.bed.settle_max_steps, case.bed.settle_kinetic_energy)
        else:
            k += sim.settle(case.bed.settle_max_steps, case.bed.settle_kinetic_energy)
        push = float(sim.wall_force(lid)[2])
        log(f"bed: pressed with {case.bed.compress_force} N{' held' if case.bed.compress_hold else ''} and settled in "
            f"{k} steps (the lid's push now {push:.3e} N); top at "
            f"{(sim.positions[:, 2].max() + r) * 1e3:.3f} mm (was {top * 1e3:.3f} mm)")
    return sim.positions


def _random_orientations(n, seed):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1)[:, None]


def _views(path_top, path_side, x, r, case, title):
    import matplotlib.pyplot as plt

    from .plot import _save
    for path, (a, b), labels in ((path_top, (0, 1), ("x [mm]", "y [mm]")), (path_side, (0, 2), ("x [mm]", "z [mm]"))):
        fig, ax = plt.subplots(figsize=(5.5, 5))
        span = max(float(np.ptp(x[:, a])), float(np.ptp(x[:, b])), 4 * r)
        ax.scatter(x[:, a] * 1e3, x[:, b] * 1e3, s=(2 * r / span * 300) ** 2, c=x[:, 2] * 1e3, cmap="viridis",
                   edgecolors="none")
        for m in case.magnets:
            c, s = np.array(m.center) * 1e3, np.array(m.size) * 1e3
            ax.add_patch(plt.Rectangle((c[a] - s[a] / 2, c[b] - s[b] / 2), s[a], s[b], fill=False, ec="r", lw=1.2))
        ax.set_aspect("equal")
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_title(title)
        fig.tight_layout()
        _save(fig, path)


def _clusters(x, r, tol=1.02):
    """Connected groups of touching spheres (centres within tol * 2 r), with each group's
    principal axis."""
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree
    pairs = cKDTree(x).query_pairs(2 * r * tol, output_type="ndarray")
    import scipy.sparse as sp
    n = len(x)
    g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    k, labels = connected_components(g, directed=False)
    out = []
    for c in range(k):
        idx = np.flatnonzero(labels == c)
        if len(idx) < 3:
            continue
        pts = x[idx]
        cen = pts.mean(axis=0)
        w, v = np.linalg.eigh(np.cov((pts - cen).T))
        out.append({"size": int(len(idx)), "centroid_m": cen.tolist(), "axis": v[:, -1].tolist(),
                    "elongation": float(math.sqrt(max(w[-1], 0) / max(w[-2], 1e-30)))})
    return out


def chain_structure(x, r: float, axis_point, tol: float = 1.02, layer: float = 2.0, min_size: int = 3):
    """The chains of the layer of balls at the top of the bed (under a magnet), seen from
    above: the balls whose centres lie within ``layer`` diameters of the topmost one, their
    touching pairs (centres within ``tol`` * 2 ``r``) that lie mostly in the horizontal
    plane (the horizontal part at least 0.7 of the bond: chains hanging from the face are
    left out), and each such bond's direction against the radial one from the vertical line
    through ``axis_point`` (the magnet's axis) at the bond's midpoint.

    Returns the mean |cos| of the bonds' angle to the radial direction (2 / pi = 0.637 for
    directions without preference, 1 for radial bonds, 0 for tangential), the share of bonds
    within 30 degrees of radial (1/3 without preference), and the chains: groups of at least
    ``min_size`` balls connected by bonds within 30 degrees of radial, their count and sizes.
    Where clusters of all contacts merge at the magnet's face (walls touching walls), these
    bonds still resolve walls that run radially. The walls' number: the azimuthal mode m
    (2 to 40) of the layer's balls between 3 diameters from the axis and 0.8 of the layer's
    outer radius with the largest |mean exp(i m phi)| (radial walls with gaps between them
    make their count the dominant mode), with that amplitude and 1 / sqrt(balls), the
    amplitude of balls placed without preference."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree
    x = np.asarray(x, float)
    top = x[:, 2].max()
    sel = np.flatnonzero(x[:, 2] >= top - layer * 2 * r)
    xs = x[sel]
    pairs = cKDTree(xs).query_pairs(2 * r * tol, output_type="ndarray")
    out = {"layer_balls": int(len(sel)), "bonds": 0, "mean_abs_cos_to_radial": None,
           "radial_share": None, "chains": 0, "chain_sizes": [], "walls_azimuthal_mode": None,
           "walls_mode_amplitude": None, "walls_mode_noise": None}
    rel = xs[:, :2] - np.asarray(axis_point, float)[:2]
    rho = np.linalg.norm(rel, axis=1)  # (the layer holds the topmost ball at least)
    ring = (rho > 3 * 2 * r) & (rho < 0.8 * rho.max())
    if ring.sum() >= 10:
        phi = np.arctan2(rel[ring, 1], rel[ring, 0])
        amp = np.array([abs(np.exp(1j * m * phi).mean()) for m in range(2, 41)])
        best = int(np.flatnonzero(amp >= amp.max() - 1e-9)[0])
        out.update(walls_azimuthal_mode=best + 2, walls_mode_amplitude=float(amp[best]),
                   walls_mode_noise=float(1 / math.sqrt(ring.sum())))
    if len(pairs) == 0:
        return out
    b = xs[pairs[:, 1]] - xs[pairs[:, 0]]
    bh = b[:, :2]
    lh = np.linalg.norm(bh, axis=1)
    mid = 0.5 * (rel[pairs[:, 0]] + rel[pairs[:, 1]])
    rm = np.linalg.norm(mid, axis=1)
    keep = (lh >= 0.7 * np.linalg.norm(b, axis=1)) & (rm > 2 * r)
    if not keep.any():
        return out
    c = np.abs(np.sum(bh[keep] * mid[keep], axis=1)) / (lh[keep] * rm[keep])
    radial = c >= math.cos(math.radians(30.0))
    pr = pairs[keep][radial]
    n = len(xs)
    g = coo_matrix((np.ones(len(pr)), (pr[:, 0], pr[:, 1])), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    sizes = np.bincount(labels)
    chains = sorted((int(v) for v in sizes if v >= min_size), reverse=True)
    out.update(bonds=int(keep.sum()), mean_abs_cos_to_radial=float(c.mean()), radial_share=float(radial.mean()),
               chains=len(chains), chain_sizes=chains[:30])
    return out


class _Stopped(Exception):
    """Raised by the `stop_after` test hook after a checkpoint."""


def run_powder_case(case: PowderCase, out: str | Path, echo=print, progress=True, resume=False,
                    stop_after: int | None = None):
    """Runs a powder case into ``out``. With ``resume``, continues from ``out/checkpoint.npz``
    (bit for bit the same as an uninterrupted run). ``stop_after`` (tests) stops the current
    run after that many steps, once its checkpoint is written. SIGINT or SIGTERM stops the run
    at its next recording boundary with a checkpoint written there
    (:class:`ferrox.interrupt.RunInterrupted`)."""
    with StopRequest() as stop:
        return _run_powder_case(case, out, echo, progress, resume, stop_after, stop)


def _run_powder_case(case: PowderCase, out: str | Path, echo, progress, resume, stop_after, stop):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines = (out / "log.txt").read_text().splitlines() if resume and (out / "log.txt").exists() else []
    files = []

    def log(msg):
        lines.append(msg)
        echo(msg)
        write_text(out / "log.txt", "\n".join(lines) + "\n")

    p = case.particles
    r = p.diameter / 2
    t0 = time.perf_counter()
    from .io.atomic import atomic_path
    ck_path = out / "checkpoint.npz"
    meta = None
    if resume:
        if not ck_path.exists() or not (out / "bed.npz").exists():
            raise ValueError(f"invalid run folder {out}: no checkpoint.npz / bed.npz to resume from")
        from .io.checkpoint import load_meta
        try:
            with open(out / "bed.npz", "rb") as fh, np.load(fh, allow_pickle=False) as z:
                bed = np.asarray(z["positions"], dtype=float)
        except Exception as e:  # noqa: BLE001
            raise ValueError(f"invalid bed {out / 'bed.npz'}: it cannot be read ({type(e).__name__}: {e})") from None
        if bed.ndim != 2 or bed.shape[1] != 3 or len(bed) != case.particles.count:
            raise ValueError(f"invalid run folder {out}: bed.npz holds {bed.shape} positions, "
                             f"the case asks for particles.count = {case.particles.count} (was the case changed?)")
        meta = load_meta(ck_path, ("friction_index", "done", "pvd", "rows", "runs"))
        log(f"resuming at run {meta['friction_index']} step {meta['done']} from {ck_path.name}")
    else:
        write_text(out / "case.resolved.toml", tomli_w.dumps(case.model_dump(exclude_none=True, exclude={"base_dir"})))
        log(f"ferrox powder case: {case.title or '(untitled)'}")
        bed = prepare_bed(case, log)
        with atomic_path(out / "bed.npz", suffix=".npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, positions=bed)
    files.append(out / "bed.npz")
    bed_top = float(bed[:, 2].max() + r)
    if case.magnet_gap is not None and case.magnets:
        zlow = min(m.center[2] - m.size[2] / 2 for m in case.magnets)
        shift = bed_top + case.magnet_gap - zlow
        case = case.model_copy(deep=True)
        for m in case.magnets:
            m.center[2] += shift
        log(f"magnets moved by {shift * 1e3:+.3f} mm along z: lowest face {case.magnet_gap * 1e3:g} mm above the bed top "
            f"({bed_top * 1e3:.3f} mm)")
    # a magnet must lie outside the bed (the method of moments needs the two apart): checked
    # on the settled bed, once the magnets are placed, before the run
    for i, m in enumerate(case.magnets):
        c, half = np.array(m.center, float), np.array(m.size, float) / 2
        d = np.maximum(np.abs(bed - c) - half, 0.0)
        inside = np.einsum("ij,ij->i", d, d) < r * r * (1 - 1e-12)
        if inside.any():
            raise ValueError(f"invalid magnets.{i} ('{m.name}'): centre {list(c)}, size {m.size} overlaps "
                             f"{int(inside.sum())} spheres of the settled bed (top at {bed_top * 1e3:.3f} mm): "
                             "a magnet must lie outside the bed")
    frictions = case.sweep.friction if case.sweep else [case.contact.friction]
    rows = {k: [] for k in ("friction", "time_s", "kinetic_energy_J", "mean_z_m", "max_z_m", "mean_Jx_T", "mean_Jy_T",
                            "mean_Jz_T", "mean_My_T", "contacts")}
    summary = {"title": case.title, "particles": p.count, "bed_top_m": bed_top, "runs": []}
    if meta is not None:
        rows = meta["rows"]
        summary["runs"] = meta["runs"]
    series_path = out / "series.csv"
    mag_spec = case.magnetization
    for fi, mu in enumerate(frictions):
        if meta is not None and fi < meta["friction_index"]:
            continue
        tag = f"mu{mu:g}" if case.sweep else ""
        walls = _container_walls(case.container, case.container.height)
        if case.run.lid_at_magnet and case.magnets:
            zlow = min(m.center[2] - m.size[2] / 2 for m in case.magnets)
            if zlow > bed_top:
                walls.append(dem.PlaneWall((0, 0, zlow), (0, 0, -1)))
        spheres = dem.Spheres(bed, r, p.density, fixed_translation=case.run.fix_positions)
        if mag_spec.kind == "soft":
            pm = dem.PowderMagnetics(sources=_magnets(case), applied_B=case.applied_B, chi=mag_spec.chi,
                                     gradient=mag_spec.gradient, gradient_delta=mag_spec.gradient_delta,
                                     resolve_displacement=mag_spec.resolve_displacement, saturation=mag_spec.saturation,
                                     saturation_mode=mag_spec.saturation_mode)
        else:
            pm = dem.PowderMagnetics(sources=_magnets(case), applied_B=case.applied_B,
                                     polarization=(mag_spec.polarization, 0.0, 0.0), gradient=mag_spec.gradient,
                                     gradient_delta=mag_spec.gradient_delta, forces=not case.run.fix_positions)
        sim = dem.DEMSimulation(spheres, _contact(case.contact, mu), walls=walls, gravity=case.gravity, dt=case.run.dt,
                                magnetics=pm)
        if mag_spec.kind == "permanent":
            if mag_spec.orientation == "random":
                sim.orientations = _random_orientations(p.count, p.seed)
        steps, every = case.run.steps, case.run.output_every
        views = case.run.views_at or [steps * case.run.dt * f for f in (0.0, 1 / 3, 2 / 3, 1.0)]
        late = [t for t in views if t > steps * case.run.dt * (1 + 1e-12)]
        if late:
            log(f"note: run.views_at times {late} s lie after the run's end ({steps * case.run.dt:.6g} s): no view there")
        view_steps = sorted({int(round(t / case.run.dt)) for t in views})
        pvd = []
        done = 0
        tr = time.perf_counter()
        if meta is not None and fi == meta["friction_index"]:
            sim.load_checkpoint(ck_path)
            done = meta["done"]
            pvd = [tuple(x) for x in meta["pvd"]]
            meta = None
        done0 = done

        def record():
            x = sim.positions
            J = sim.polarization
            rows["friction"].append(mu)
            rows["time_s"].append(sim.time)
            rows["kinetic_energy_J"].append(sim.kinetic_energy())
            rows["mean_z_m"].append(float(x[:, 2].mean()))
            rows["max_z_m"].append(float(x[:, 2].max()))
            for k, c in zip(("mean_Jx_T", "mean_Jy_T", "mean_Jz_T"), J.mean(axis=0)):
                rows[k].append(float(c))
            rows["mean_My_T"].append(float(J[:, 1].mean()))
            rows["contacts"].append(sim.contact_counts()[0])
            name = f"particles{('_' + tag) if tag else ''}_{done:07d}.vtu"
            write_points_vtp(out / name, x, {"radius_m": np.full(p.count, r), "velocity_m_per_s": sim.velocities,
                                             "J_T": J, "angular_velocity_rad_per_s": sim.angular_velocities})
            pvd.append((sim.time, name))

        sim._sim.prime()  # forces and magnetizations at t = 0 (a restored state is kept as it is)
        since_ck = 0
        while done < steps:
            nxt = min([done + every] + [s for s in view_steps if s > done] + [steps])
            if done in view_steps:
                _views(out / f"top{('_' + tag) if tag else ''}_{done:07d}.png", out / f"side{('_' + tag) if tag else ''}_{done:07d}.png",
                       sim.positions, r, case, f"t = {sim.time * 1e3:.2f} ms")
            if done % every == 0:
                record()
            sim.run(nxt - done)
            since_ck += nxt - done
            done = nxt
            if done < steps and (since_ck >= case.run.checkpoint_every or (stop_after is not None and done - done0 >= stop_after) or stop):
                sim.save_checkpoint(ck_path, {"friction_index": fi, "done": done, "rows": rows, "pvd": pvd,
                                              "runs": summary["runs"]})
                since_ck = 0
                if stop_after is not None and done - done0 >= stop_after:
                    raise _Stopped(f"stopped after {done} steps (checkpoint written)")
                if stop:
                    log(f"stopped on {signal.Signals(stop.signum).name} at step {done} of {tag or 'the run'} "
                        f"(checkpoint written; `ferrox resume {out}` continues)")
                    raise RunInterrupted(done, ck_path, stop.signum)
            if progress:
                el = time.perf_counter() - tr
                echo(f"  [{tag or 'run'}] step {done}/{steps} t = {sim.time * 1e3:.3f} ms, "
                     f"{el:.0f} s, ETA {el / max(done - done0, 1) * (steps - done):.0f} s", )
        record()
        if steps in view_steps:
            _views(out / f"top{('_' + tag) if tag else ''}_{done:07d}.png", out / f"side{('_' + tag) if tag else ''}_{done:07d}.png",
                   sim.positions, r, case, f"t = {sim.time * 1e3:.2f} ms")
        pvd_name = f"particles{('_' + tag) if tag else ''}.pvd"
        write_text(out / pvd_name, '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n<Collection>\n'
                   + "".join(f'<DataSet timestep="{t:.9g}" file="{f}"/>\n' for t, f in pvd) + "</Collection>\n</VTKFile>\n")
        write_csv(series_path, {k: np.asarray(v) for k, v in rows.items()})
        timings = sim.timings()
        res = {"friction": mu, "timings_s": timings, "final_time_s": sim.time}
        mask = np.asarray(rows["friction"]) == mu
        ke = np.asarray(rows["kinetic_energy_J"])[mask]
        tt = np.asarray(rows["time_s"])[mask]
        if len(ke) > 2 and ke.max() > 0:
            above = np.flatnonzero(ke > 0.01 * ke.max())
            res["steady_after_s"] = float(tt[above[-1] + 1]) if above[-1] + 1 < len(tt) else None
        if mag_spec.kind == "soft":
            cl = _clusters(sim.positions, r)
            if case.magnets:
                mc = np.array(case.magnets[0].center)
                cos = []
                for c in cl:
                    d = np.array(c["centroid_m"]) - mc
                    cos.append(abs(float(np.dot(d / np.linalg.norm(d), c["axis"]))))
                res["clusters"] = {"count": len(cl), "sizes": sorted((c["size"] for c in cl), reverse=True)[:20],
                                   "mean_abs_cos_axis_to_radial": float(np.mean(cos)) if cos else None,
                                   "mean_elongation": float(np.mean([c["elongation"] for c in cl])) if cl else None}
                res["top_layer_chains"] = chain_structure(sim.positions, r, mc)
        else:
            res["final_mean_Jy_T"] = float(sim.polarization[:, 1].mean())
        if case.surface_map is not None:
            res["surface_map"] = _surface_map(case, sim, bed, r, out, tag)
        log(f"run {tag or ''}: {json.dumps(res)}")
        summary["runs"].append(res)
    files.append(series_path)
    if ck_path.exists():
        ck_path.unlink()  # the run is complete
    _series_plots(out, rows, frictions, mag_spec.kind)
    summary["wall_s"] = time.perf_counter() - t0
    write_text(out / "summary.json", json.dumps(summary, indent=2))
    log(f"done in {summary['wall_s']:.1f} s: {out.resolve()}")
    return summary


def _surface_map(case, sim, bed, r, out, tag):
    """B_z on a plane `height_above` over the top of the bed, over its footprint."""
    sm = case.surface_map
    z = float(bed[:, 2].max() + r + sm.height_above)
    lo, hi = bed[:, :2].min(axis=0) - r, bed[:, :2].max(axis=0) + r
    u = np.linspace(lo[0], hi[0], sm.shape[0])
    v = np.linspace(lo[1], hi[1], sm.shape[1])
    U, W = np.meshgrid(u, v, indexing="ij")
    pts = np.column_stack([U.ravel(), W.ravel(), np.full(U.size, z)])
    # the particles as uniformly magnetized spheres (+ the applied field and magnets)
    J = sim.polarization
    srcs = [mg.SphereMagnet(center=c, radius=r, polarization=j) for c, j in zip(sim.positions, J)]
    system = mg.MagneticSystem(sources=srcs + _magnets(case), applied_H=np.asarray(case.applied_B) / MU0)
    Bz = system.unsolved().B(pts)[:, 2]
    name = f"surface_Bz{('_' + tag) if tag else ''}"
    write_csv(out / f"{name}.csv", {"x_m": pts[:, 0], "y_m": pts[:, 1], "z_m": pts[:, 2], "Bz_T": Bz})
    from .plot import plane_map
    plane_map(out / f"{name}.png", u * 1e3, v * 1e3, Bz.reshape(U.shape) * 1e3, "B_z [mT]",
              f"B_z {sm.height_above * 1e3:g} mm above the compact {tag}")
    return {"z_m": z, "mean_Bz_T": float(Bz.mean()), "std_Bz_T": float(Bz.std()), "min_Bz_T": float(Bz.min()),
            "max_Bz_T": float(Bz.max()), "mean_abs_Bz_T": float(np.abs(Bz).mean())}


def _series_plots(out, rows, frictions, kind):
    import matplotlib.pyplot as plt

    from .plot import _save
    f = np.asarray(rows["friction"])
    t = np.asarray(rows["time_s"]) * 1e3
    fig, ax = plt.subplots(figsize=(7, 4.2))
    key = "mean_My_T" if kind == "permanent" else "kinetic_energy_J"
    for mu in frictions:
        m = f == mu
        ax.plot(t[m], np.asarray(rows[key])[m], label=f"friction {mu:g}")
    ax.set_xlabel("time [ms]")
    ax.set_ylabel(key)
    if kind != "permanent":
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    _save(fig, out / f"series_{key}.png")
