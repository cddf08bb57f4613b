"""Incompressible free-surface fluid by the weighted-least-squares meshfree method (WLSM,
thesis Sec. 2.1): particles carry velocity and pressure; derivatives come from local weighted
quadratic fits; a semi-implicit projection (corrected eqs. 2.4-2.6) with the pressure Poisson
equation solved by BiCGStab(2), P = gamma * kappa on the free surface, and wall particles
carrying the generalized wall pressure of Adami et al. (2012).

SI units: positions [m], velocities [m/s], density [kg/m^3], viscosity (dynamic) [Pa s],
surface tension [N/m], pressure [Pa]. The time loop runs in Rust (``ferrox._core.FluidSim``)
with the GIL released.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import _core
from ._validate import count as _count
from ._validate import points as _points
from ._validate import scalar as _scalar
from ._validate import vec3 as _vec3
from .magnetics import PartialCells, _partial

SolverError = _core.SolverError

FLUID, WALL = 0, 1


@dataclass(frozen=True)
class WallParticles:
    """Fixed wall particles and the unit normal of their wall (pointing into the fluid)."""

    positions: np.ndarray
    normals: np.ndarray

    def __post_init__(self):
        x, _ = _points("walls.positions", self.positions)
        nrm, _ = _points("walls.normals", self.normals)
        if len(x) != len(nrm):
            raise ValueError(f"invalid walls.normals: {len(nrm)} rows, expected one per wall particle ({len(x)})")
        ln = np.linalg.norm(nrm, axis=1)
        if len(ln) and np.abs(ln - 1.0).max() > 1e-6:
            raise ValueError("invalid walls.normals: every row must be a unit vector")
        object.__setattr__(self, "positions", x)
        object.__setattr__(self, "normals", nrm)

    def __add__(self, other: "WallParticles") -> "WallParticles":
        return WallParticles(np.vstack([self.positions, other.positions]), np.vstack([self.normals, other.normals]))

    def __len__(self):
        return len(self.positions)

    def wall_law(self, which: str):
        """The ``wall_law`` argument of :class:`FluidSimulation` for ``which`` walls: "none"
        (None), "all" (True) or "floor" (the particles whose normal points up, within 2.6
        degrees: the floor of a box or a cylinder)."""
        if which == "none":
            return None
        if which == "all":
            return True
        if which == "floor":
            return self.normals[:, 2] > 0.999
        raise ValueError(f"invalid wall_law = {which!r}: allowed 'none', 'floor', 'all'")


def _lattice(lo, hi, spacing):
    """Cell centres lo + (i + 1/2) h of the lattice filling [lo, hi]."""
    n = np.maximum(np.round((hi - lo) / spacing).astype(int), 0)
    axes = [lo[d] + (np.arange(n[d]) + 0.5) * spacing for d in range(3)]
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([a.ravel() for a in g], axis=1)


def fluid_block(lo, hi, spacing: float) -> np.ndarray:
    """Fluid particles on the cubic lattice of the box [lo, hi] (cell centres) [m]."""
    lo = _vec3("lo", lo)
    hi = _vec3("hi", hi)
    _scalar("spacing", spacing, lo=0.0, lo_open=True)
    if np.any(hi <= lo):
        raise ValueError(f"invalid block: hi {hi.tolist()} must exceed lo {lo.tolist()} in every axis")
    return _lattice(lo, hi, spacing)


def default_wall_layers(radius_factor: float) -> int:
    """Layers of wall particles so that fluid next to a wall has a full neighbourhood."""
    return int(math.ceil(radius_factor))


def box_walls(lo, hi, spacing: float, layers: int = 3, top: float | None = None, lid: bool = False) -> WallParticles:
    """Wall particles around the box [lo, hi] (the fluid domain): floor and four sides, up to
    ``top`` (default hi_z), and a lid when ``lid``. ``layers`` wall layers of ``spacing``."""
    lo = _vec3("lo", lo)
    hi = _vec3("hi", hi)
    _scalar("spacing", spacing, lo=0.0, lo_open=True)
    if int(layers) < 1:
        raise ValueError(f"invalid layers = {layers}: at least 1")
    top = hi[2] if top is None else float(top)
    inner_hi = hi.copy()
    inner_hi[2] = top
    if lid:
        inner_hi[2] = hi[2]
    pad = layers * spacing
    outer_lo = lo - pad
    outer_hi = inner_hi + pad
    if not lid:
        outer_hi[2] = top
    pts = _lattice(outer_lo, outer_hi, spacing)
    inside = np.all((pts > lo) & (pts < inner_hi), axis=1)
    pts = pts[~inside]
    d = np.clip(pts, lo, inner_hi) - pts
    ln = np.linalg.norm(d, axis=1)
    return WallParticles(pts, d / ln[:, None])


def channel_walls(lo, hi, spacing: float, layers: int = 3) -> WallParticles:
    """Floor and ceiling of a channel whose fluid fills [lo, hi]: ``layers`` wall layers below
    lo_z and above hi_z over the footprint [lo_x, hi_x] x [lo_y, hi_y], no side walls (for a
    domain periodic in x and y, ``FluidSimulation(..., periodic=(True, True, False))``)."""
    lo = _vec3("lo", lo)
    hi = _vec3("hi", hi)
    _scalar("spacing", spacing, lo=0.0, lo_open=True)
    if int(layers) < 1:
        raise ValueError(f"invalid layers = {layers}: at least 1")
    if np.any(hi <= lo):
        raise ValueError(f"invalid channel: hi {hi.tolist()} must exceed lo {lo.tolist()} in every axis")
    pad = int(layers) * spacing
    floor = _lattice(np.array([lo[0], lo[1], lo[2] - pad]), np.array([hi[0], hi[1], lo[2]]), spacing)
    ceil = _lattice(np.array([lo[0], lo[1], hi[2]]), np.array([hi[0], hi[1], hi[2] + pad]), spacing)
    nrm = np.vstack([np.tile([0.0, 0.0, 1.0], (len(floor), 1)), np.tile([0.0, 0.0, -1.0], (len(ceil), 1))])
    return WallParticles(np.vstack([floor, ceil]), nrm)


def cylinder_walls(center, radius: float, height: float, spacing: float, layers: int = 3) -> WallParticles:
    """Wall particles of an open cylindrical container (axis z) whose inside is the disk of
    ``radius`` around ``center`` (the bottom centre) up to ``height``: floor and side."""
    c = _vec3("center", center)
    _scalar("radius", radius, lo=0.0, lo_open=True)
    _scalar("height", height, lo=0.0, lo_open=True)
    _scalar("spacing", spacing, lo=0.0, lo_open=True)
    pad = layers * spacing
    lo = c + np.array([-radius - pad, -radius - pad, -pad])
    hi = c + np.array([radius + pad, radius + pad, height])
    # a lattice aligned with the centre so fluid and walls interleave
    pts = _lattice(lo, hi, spacing)
    rel = pts - c
    r = np.hypot(rel[:, 0], rel[:, 1])
    inside = (r < radius) & (rel[:, 2] > 0.0)
    keep = ~inside & (r < radius + pad)
    pts, rel, r = pts[keep], rel[keep], r[keep]
    # normal: toward the nearest point of the inside (clamp r to radius, z to >= 0)
    scale = np.where(r > radius, radius / np.maximum(r, 1e-300), 1.0)
    near = np.stack([rel[:, 0] * scale, rel[:, 1] * scale, np.maximum(rel[:, 2], 0.0)], axis=1)
    d = near - rel
    ln = np.linalg.norm(d, axis=1)
    return WallParticles(pts, d / ln[:, None])


def cylinder_fluid(center, radius: float, depth: float, spacing: float) -> np.ndarray:
    """Fluid particles filling the cylinder of ``radius`` to ``depth`` above ``center``, on the
    lattice of :func:`cylinder_walls`: cut at ``radius`` as the walls are, so that fluid and
    walls fill the lattice with no gap between them (a fluid at rest is at rest; a cut half a
    spacing further in leaves a ring of missing cells that the rim falls into at ~50 mm/s in
    the dome's first steps, docs/benchmarks.md)."""
    c = _vec3("center", center)
    _scalar("radius", radius, lo=0.0, lo_open=True)
    _scalar("depth", depth, lo=0.0, lo_open=True)
    _scalar("spacing", spacing, lo=0.0, lo_open=True)
    pts = _lattice(c + np.array([-radius, -radius, 0.0]), c + np.array([radius, radius, depth]), spacing)
    rel = pts - c
    return pts[np.hypot(rel[:, 0], rel[:, 1]) < radius]


def droplet(radius: float, spacing: float, center=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A sphere of particles on concentric shells of radius (k + 1/2) h, each a Fibonacci
    sphere with about area / h^2 points: a smooth surface (a lattice-cut sphere is a
    staircase, whose local curvature is noise)."""
    _scalar("radius", radius, lo=0.0, lo_open=True)
    _scalar("spacing", spacing, lo=0.0, lo_open=True)
    c = _vec3("center", center)
    n_shells = int(round(radius / spacing))
    if n_shells < 2:
        raise ValueError(f"invalid radius = {radius}: at least 2 spacings")
    pts = []
    golden = math.pi * (3.0 - math.sqrt(5.0))
    for k in range(n_shells):
        r = (k + 0.5) * spacing
        m = max(1, int(round(4.0 * math.pi * r * r / spacing ** 2)))
        q = np.arange(m)
        z = 1.0 - 2.0 * (q + 0.5) / m
        rr = np.sqrt(1.0 - z * z)
        th = golden * q + 0.7 * k
        pts.append(np.stack([r * rr * np.cos(th), r * rr * np.sin(th), r * z], axis=1))
    return np.vstack(pts) + c


class FerrofluidMagnetics:
    """Makes the fluid a ferrofluid (thesis Ch. 3): every fluid particle is a cube element of
    the method of moments (side = the spacing) with susceptibility ``chi`` (= mu_r - 1).

    ``sources``: magnets, conductors, coils (ferrox.magnetics objects); ``applied_H`` a
    uniform field [A/m] (or ``applied_B`` [T] = mu0 H). ``solve``: ``"grouped"`` (voxels of
    edge ``voxel`` [m], the thesis's Sec. 2.2.4; voxels with fewer than ``min_particles`` are
    dropped) or ``"direct"`` (every particle its own element: a dense interaction, small
    bodies only). ``force``: ``"kelvin"`` (the Kelvin density mu0 (M . grad) H plus the normal
    traction mu0 M_n^2 / 2 on the free surface; the default) or ``"thesis"`` (grad(M . H_i)
    as the thesis writes it, no surface term; 2.3x the Kelvin density at chi = 0.5). The
    magnetic solve runs every ``every`` fluid steps (magnetizations held between, moving with
    their particles), or, with ``resolve_displacement`` > 0, once any fluid particle has moved
    that many spacings since the last solve (``every`` is then the longest hold); each solve
    after a hold records the relative change it found in the held magnetizations
    (``FluidSimulation.magnetic_stats()``: ``hold_change_mean`` / ``hold_change_max``).
    ``formulation``: ``"potential"`` (default: the force, a gradient grad(phi), enters through
    the free-surface pressure of the modified pressure P - phi; a fluid at rest stays at rest)
    or ``"body-force"`` (grad(phi) in the predictor). ``grouping``: ``"bin"`` (the thesis's
    voxels, each particle in the voxel holding its centre) or ``"smooth"`` (trilinear spread
    onto a fixed voxel lattice: magnetizations continuous in the particle positions, so held
    solutions move smoothly; see ``MagneticSystem.solve``). ``partial_cells``: the accuracy of
    the grouped solve's product for the partly filled voxels (a ``ferrox.PartialCells``; None
    for dense blocks)."""

    def __init__(self, sources=(), applied_H=None, applied_B=None, *, chi: float, solve: str = "grouped",
                 voxel: float | None = None, min_particles: int = 1, force: str = "kelvin", every: int = 1,
                 tolerance: float = 1e-8, formulation: str = "potential", resolve_displacement: float = 0.0,
                 grouping: str = "bin", partial_cells: PartialCells | None = PartialCells()):
        from .magnetics import external_sources
        self.partial_cells = _partial(partial_cells)
        self.sources, self.applied_H = external_sources(sources, applied_H, applied_B)
        if not self.sources and not np.any(self.applied_H != 0):
            raise ValueError("invalid magnetics: no sources and no applied field")
        self.chi = _scalar("chi", chi, lo=0.0, lo_open=True)
        if solve not in ("grouped", "direct"):
            raise ValueError(f"invalid magnetics.solve = {solve!r}: allowed 'grouped' or 'direct'")
        self.solve = solve
        if solve == "grouped":
            if voxel is None:
                raise ValueError("invalid magnetics.voxel = None: the grouped solve needs a voxel edge [m]")
            _scalar("voxel", voxel, lo=0.0, lo_open=True)
        self.voxel = 0.0 if voxel is None else float(voxel)
        self.min_particles = _count("magnetics.min_particles", min_particles, lo=1)
        if grouping not in ("bin", "smooth"):
            raise ValueError(f"invalid magnetics.grouping = {grouping!r}: allowed 'bin' (the thesis's) or 'smooth'")
        if grouping != "bin" and solve != "grouped":
            raise ValueError(f"invalid magnetics.grouping = {grouping!r}: only the grouped solve groups (solve = {solve!r})")
        self.grouping = grouping
        if force not in ("kelvin", "thesis"):
            raise ValueError(f"invalid magnetics.force = {force!r}: allowed 'kelvin' or 'thesis'")
        self.force = force
        self.every = _count("magnetics.every (fluid steps per magnetic update)", every, lo=1)
        self.resolve_displacement = _scalar("magnetics.resolve_displacement", resolve_displacement, lo=0.0)
        self.tolerance = _scalar("tolerance", tolerance, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        if formulation not in ("potential", "body-force"):
            raise ValueError(f"invalid magnetics.formulation = {formulation!r}: allowed 'potential' or 'body-force'")
        self.formulation = formulation

    def _core_system(self):
        from .magnetics import core_sources
        return core_sources(self.sources, self.applied_H)

    def _attach(self, sim, spacing):
        if self.solve == "grouped" and self.voxel < spacing:
            raise ValueError(f"invalid magnetics.voxel = {self.voxel}: at least the particle spacing {spacing} m")
        sim.set_magnetics(self._core_system(), self.chi, self.solve, self.voxel, self.min_particles, self.force,
                          self.every, self.tolerance, self.formulation, self.resolve_displacement, self.grouping,
                          self.partial_cells)


def ferrofluid_force_check(magnetics: FerrofluidMagnetics, positions, area, spacing: float,
                           radius_factor: float = 3.1) -> dict:
    """The total magnetic force [N] on a ferrofluid body at rest (particle centres
    ``positions`` on a lattice of ``spacing``; ``area``: each particle's outward surface area
    vector [m^2], zero inside), solved with every particle its own element: the Kelvin density
    (to the outer particles' centres, ``kelvin_volume``, and over the half-layer beyond them,
    ``kelvin_half_layer``), the normal traction (``kelvin_traction``), the thesis's density
    (``thesis``), each element in the field of all the others (``elementwise``), and the
    independent ``reference``: minus the force on the magnets from their surface charges."""
    x, _ = _points("positions", positions)
    a, _ = _points("area", area)
    if len(a) != len(x):
        raise ValueError(f"invalid area: {len(a)} rows, expected one per particle ({len(x)})")
    _scalar("spacing", spacing, lo=0.0, lo_open=True)
    return _core.ferrofluid_force_check(magnetics._core_system(), magnetics.chi, float(spacing),
                                        np.ascontiguousarray(x), np.ascontiguousarray(a), float(radius_factor))


# Defaults of the collision stabilizer (docs/theory.md), the case files' too.
COLLISION_DISTANCE = 0.9  # [spacings]
COLLISION_RESTITUTION = 0.2


def _pressure_preconditioner_ok(p) -> bool:
    if p in ("jacobi", "jacobi-f64", "amg"):
        return True
    if p == "ssor":
        return True
    if isinstance(p, str) and p.startswith("amg:"):
        k = p[4:]
        return k.isdigit() and int(k) >= 2
    if isinstance(p, str) and p.startswith("ssor:"):
        k = p[5:]
        return k.isdigit() and 1 <= int(k) <= 1024
    return False


class FluidSimulation:
    """A WLSM incompressible free-surface fluid with wall particles.

    ``fluid``: (n, 3) fluid particle positions [m]; ``walls``: :class:`WallParticles` (or
    None); ``spacing``: the initial particle spacing h [m]; ``radius_factor``: influence
    radius R / h; ``dt``: a fixed step [s] or ``"adaptive"`` (CFL ``cfl``, viscous and
    capillary limits, at most ``dt_max``); ``pressure_tolerance``: BiCGStab(2) relative
    residual; ``pressure_preconditioner``: ``"jacobi"`` (the diagonal; the Krylov products on
    the matrix's values rounded to f32, refined in f64 until the residual on the f64 matrix
    meets the tolerance: 8 bytes per entry streamed instead of 12),
    ``"jacobi-f64"`` (the diagonal, every product in f64), or
    ``"amg"`` (one smoothed-aggregation multigrid cycle per application, the hierarchy rebuilt
    each step; BiCGStab(2) products flat in the resolution, faster where Jacobi needs more than
    ~150 products per step, e.g. a 1e5-particle dam break, slower on thin layers such as the
    dome; a step where it fails is solved with Jacobi and reports ``pressure_fallback``), or
    ``"amg:K"`` (K >= 2: the hierarchy built at steps that are multiples of K and reused as a
    fixed preconditioner in between, rows matched by particle, new rows on the diagonal; a
    failed solve rebuilds it; measured 2.1x less pressure time than ``"amg"`` at K = 10 on a
    1e5-particle dam break; a run resumed from a checkpoint at a multiple of K continues bit
    for bit), or ``"ssor"`` / ``"ssor:B"`` (the default: block SSOR, relaxation 1.5, over
    1 <= B <= 1024 blocks of consecutive rows swept side by side, 2 by default; Eisenstat's
    form, so an application costs about one product; the Krylov operator on f32 values
    refined in f64 as with ``"jacobi"``, a pass that stalls finished by Jacobi in f64; the
    blocks depend on B alone, not on the threads; the pressure solve of the 0.5 mm dome in
    about a third of Jacobi's applications and 1.6-1.9x faster, of the a / h = 20 dam break
    2.8x): the same pressure to the tolerance (docs/benchmarks.md); ``density_correction``: relaxation beta of the one-sided
    number-density term in the pressure source (0 turns it off); ``collision_distance`` (in spacings, 0 turns it off)
    and ``collision_restitution``: the collision stabilizer, an inelastic collision between
    two fluid particles that still approach each other closer than that distance (see
    docs/theory.md; counted per step as ``collisions`` in :meth:`last_report`);
    ``stencil_reuse`` (in spacings, 0 to 0.1; 0, the default, fits every step): a step keeps
    the last fitted WLSM stencils while no neighbour of any stencil has moved relative to its
    centre by more than that since the fit (a translation keeps them exact; the bound controls
    the deformation, and the operators' error is of that order); for small fixed steps, where
    the fluid deforms by thousandths of a spacing per step (on the ferrofluid dome 1e-3 put the
    rise 4-12 % ahead from 10 to 20 ms, docs/validation.md); not with periodic axes (counted
    as ``stencil_reuses`` in :meth:`timings`; checkpoints carry the fit's positions, so a
    resumed run continues bit for bit);
    ``smagorinsky`` (0 to 0.3; 0, the default, turns it off): the Smagorinsky constant C_s of
    a sub-particle-scale eddy viscosity nu_t = (C_s h)^2 |S| (the LES closure of MPS and SPH
    for flows the particles do not resolve, e.g. a dam break's surge at water's viscosity;
    C_s = 0.12 is DualSPHysics's): the acceleration div(2 nu_t S) is added to the molecular
    viscous term and nu_t enters the viscous step limit (docs/theory.md; the largest nu_t of
    a step is ``eddy_viscosity_max`` in :meth:`last_report`);
    ``wall_law``: None (the default: no-slip walls, the molecular viscosity alone), True (every
    wall) or one boolean per wall particle: the walls whose fluid takes the smooth-wall law of
    the wall, u / u_tau = ln(y u_tau / nu) / 0.41 + 5.2, i.e. the first fluid layer over them
    feels the wall stress rho u_tau^2 where it exceeds the viscous sublayer's mu u / y (a
    turbulent boundary layer whose sublayer is thinner than the particles; nothing changes
    where y+ < 11; counted per step as ``wall_law`` in :meth:`last_report`);
    ``bounds``: a fluid particle leaving this box stops the run (default: the
    particles' box grown by 10 influence radii); ``periodic``: three booleans, the axes along
    which the domain repeats with the period ``bounds`` (required then; every particle, walls
    included, inside ``[lo, hi)`` on those axes, the period longer than two influence radii;
    a fluid with no free surface has its pressure fixed to 0 at one particle); ``magnetics``: a
    :class:`FerrofluidMagnetics` makes the fluid a ferrofluid (not with periodic axes).
    """

    def __init__(self, fluid, walls: WallParticles | None = None, *, spacing: float, density: float = 1000.0,
                 viscosity: float = 1e-3, surface_tension: float = 0.0, gravity=(0.0, 0.0, -9.81),
                 velocities=None, radius_factor: float = 2.6, surface_threshold: float = 0.97,
                 dt="adaptive", cfl: float = 0.2, dt_max: float = 1e-3, pressure_tolerance: float = 1e-8,
                 max_pressure_iterations: int = 20000, pressure_preconditioner: str = "ssor",
                 density_correction: float = 0.05,
                 collision_distance: float = COLLISION_DISTANCE, collision_restitution: float = COLLISION_RESTITUTION,
                 stencil_reuse: float = 0.0, smagorinsky: float = 0.0, wall_law=None, bounds=None, periodic=(False, False, False), magnetics: FerrofluidMagnetics | None = None):
        xf, _ = _points("fluid", fluid)
        if len(xf) == 0:
            raise ValueError("invalid fluid: no particles")
        _scalar("spacing", spacing, lo=0.0, lo_open=True)
        walls = walls if walls is not None else WallParticles(np.zeros((0, 3)), np.zeros((0, 3)))
        if not isinstance(walls, WallParticles):
            raise ValueError("invalid walls: expected WallParticles (e.g. ferrox.box_walls(...))")
        if velocities is None:
            vf = np.zeros_like(xf)
        else:
            vf, _ = _points("velocities", velocities)
            if len(vf) != len(xf):
                raise ValueError(f"invalid velocities: {len(vf)} rows, expected one per fluid particle ({len(xf)})")
        if isinstance(dt, str):
            if dt != "adaptive":
                raise ValueError(f"invalid dt = {dt!r}: a number [s] or 'adaptive'")
            dt_fixed = 0.0
        else:
            dt_fixed = _scalar("dt", dt, lo=0.0, lo_open=True)
        _scalar("stencil_reuse", stencil_reuse, lo=0.0, hi=0.1)
        _scalar("smagorinsky", smagorinsky, lo=0.0, hi=0.3)
        if not _pressure_preconditioner_ok(pressure_preconditioner):
            raise ValueError(f"invalid pressure_preconditioner = {pressure_preconditioner!r}: 'jacobi', 'jacobi-f64', 'amg', 'amg:K' "
                             "(K >= 2: the multigrid hierarchy rebuilt every K steps, reused in between), 'ssor' or 'ssor:B' "
                             "(1 <= B <= 1024 row blocks)")
        self.n_fluid = len(xf)
        x = np.vstack([xf, walls.positions])
        v = np.vstack([vf, np.zeros_like(walls.positions)])
        kind = np.concatenate([np.zeros(len(xf), np.uint8), np.ones(len(walls), np.uint8)])
        nrm = np.vstack([np.zeros_like(xf), walls.normals])
        try:
            per = tuple(periodic)
        except TypeError:
            per = ()
        if len(per) != 3 or not all(isinstance(b, (bool, np.bool_)) for b in per):
            raise ValueError(f"invalid periodic = {periodic!r}: three booleans (x, y, z)")
        per = tuple(bool(b) for b in per)
        if any(per) and bounds is None:
            raise ValueError(f"invalid periodic = {per}: periodic axes need bounds (the period box)")
        if any(per) and magnetics is not None:
            raise ValueError("invalid magnetics: a ferrofluid on a periodic domain is not supported")
        if bounds is None:
            grow = 10.0 * radius_factor * spacing
            lo, hi = x.min(axis=0) - grow, x.max(axis=0) + grow
        else:
            lo, hi = _vec3("bounds[0]", bounds[0]), _vec3("bounds[1]", bounds[1])
        self.spacing = float(spacing)
        self.density = float(density)
        self._sim = _core.FluidSim(
            np.ascontiguousarray(x), np.ascontiguousarray(v), kind, np.ascontiguousarray(nrm), float(density),
            float(viscosity), float(surface_tension), _vec3("gravity", gravity), float(spacing), float(radius_factor),
            float(surface_threshold), dt_fixed, float(cfl), 0.125, 0.5, float(dt_max), float(pressure_tolerance),
            _count("max_pressure_iterations", max_pressure_iterations, lo=1), 2, float(density_correction), lo, hi, per,
            float(collision_distance), float(collision_restitution), pressure_preconditioner, float(stencil_reuse),
            float(smagorinsky))
        if wall_law is not None and wall_law is not False:
            if wall_law is True:
                mask = np.ones(len(walls), bool)
            else:
                mask = np.asarray(wall_law)
                if mask.dtype != bool or mask.shape != (len(walls),):
                    raise ValueError(f"invalid wall_law: {mask.dtype} array of shape {mask.shape}; expected None, True or "
                                     f"one boolean per wall particle ({len(walls)})")
            self._sim.set_wall_law(np.concatenate([np.zeros(len(xf), bool), mask]))
        self.magnetics = magnetics
        if magnetics is not None:
            if not isinstance(magnetics, FerrofluidMagnetics):
                raise ValueError(f"invalid magnetics = {magnetics!r}: expected ferrox.FerrofluidMagnetics")
            magnetics._attach(self._sim, float(spacing))

    def run(self, steps: int | None = None, until: float | None = None, check_every: int = 10) -> int:
        """Advances ``steps`` steps and/or until time ``until`` [s]; returns the steps taken.
        On an instability (NaN, a particle leaving the bounds, a pressure solve that does not
        converge) raises :class:`SolverError` with the state put back to the last good step."""
        if steps is None and until is None:
            raise ValueError("invalid run: give steps and/or until")
        if steps is not None:
            steps = _count("steps", steps, lo=0)
        if until is not None:
            _scalar("until", until, lo=0.0)
        n = steps if steps is not None else 2 ** 62
        return self._sim.run(n, None if until is None else float(until), _count("check_every", check_every, lo=1))

    # -- state (fluid particles first, then walls, as built)
    @property
    def positions(self) -> np.ndarray:
        """Fluid particle positions [m]."""
        return self._sim.positions[: self.n_fluid]

    @property
    def velocities(self) -> np.ndarray:
        return self._sim.velocities[: self.n_fluid]

    @property
    def pressure(self) -> np.ndarray:
        """Fluid particle pressure [Pa] (gauge: 0 is the ambient). For a ferrofluid in the
        potential formulation the solve is for P - phi; this returns P."""
        p = self._sim.pressure[: self.n_fluid]
        if self._sim.modified_pressure:
            phi = self._sim.magnetic_potential
            if len(phi):
                p = p + phi[: self.n_fluid]
        return p

    @property
    def wall_pressure(self) -> np.ndarray:
        """Wall particle pressure [Pa] (for a ferrofluid in the potential formulation the
        modified P - phi)."""
        return self._sim.pressure[self.n_fluid:]

    @property
    def wall_positions(self) -> np.ndarray:
        return self._sim.positions[self.n_fluid:]

    @property
    def surface(self) -> np.ndarray:
        """True for fluid particles on the free surface (last step)."""
        return self._sim.surface[: self.n_fluid]

    @property
    def curvature(self) -> np.ndarray:
        """Total curvature kappa [1/m] at surface particles (last step)."""
        return self._sim.curvature[: self.n_fluid]

    @property
    def number_density(self) -> np.ndarray:
        """Number density over the lattice reference n / n0 (last step)."""
        return self._sim.number_density[: self.n_fluid]

    @property
    def time(self) -> float:
        return self._sim.time

    @property
    def step(self) -> int:
        return self._sim.step

    def last_report(self) -> dict:
        """The last step: dt, pressure iterations and residual, counts of surface particles,
        fallbacks (linear fits, MPS Laplacians, curvature), wall guard activations, particles
        that took a collision impulse (``collisions``)."""
        return self._sim.last_report()

    def timings(self) -> dict:
        """Accumulated seconds per phase (stencils, surface, assembly, pressure_solve, update,
        run), and counts: pressure_iterations, steps, neighbour_searches and neighbour_reuses
        (steps whose neighbour candidates were searched anew / kept from an earlier step)."""
        return self._sim.timings()

    @property
    def magnetization(self) -> np.ndarray:
        """Magnetization M [A/m] of the fluid particles at the last magnetic update."""
        m = self._sim.magnetization
        return m[: self.n_fluid] if len(m) else np.zeros((self.n_fluid, 3))

    @property
    def magnetic_force(self) -> np.ndarray:
        """Magnetic force density [N/m^3] on the fluid particles at the last step."""
        f = self._sim.magnetic_force
        return f[: self.n_fluid] if len(f) else np.zeros((self.n_fluid, 3))

    def magnetic_stats(self) -> dict:
        """Magnetic solves so far, the last one's GMRES iterations, residual and element
        count, and seconds in the solve and the force."""
        return self._sim.magnetic_stats()

    def kinetic_energy(self) -> float:
        v = self.velocities
        return 0.5 * self.density * self.spacing ** 3 * float((v * v).sum())

    # -- checkpoints
    _SCALARS = {"time": float, "step": int, "run_seconds": float, "mag_last_step": int}

    def save_checkpoint(self, path, meta: dict | None = None) -> Path:
        """Writes the state (positions, velocities, pressure, time) and ``meta`` to ``path``
        (.npz) atomically; :meth:`load_checkpoint` on a simulation built the same way
        continues bit for bit."""
        from .io.checkpoint import save_state
        return save_state(path, self._sim.get_state(), meta)

    def load_checkpoint(self, path) -> dict:
        from .io.checkpoint import load_state
        d, meta = load_state(path, self._SCALARS)
        self._sim.set_state(d)
        return meta
