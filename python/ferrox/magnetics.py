"""Magnetostatics by the method of moments: sources, magnetizable bodies, the system and its
solution.

Units are SI throughout. Magnetic quantities are named by what they are:
``polarization`` J [T] (= mu0 M), ``magnetization`` M [A/m], ``H`` [A/m], ``B`` [T].
Every magnetizable element is a uniformly magnetized cuboid (or sphere) with linear isotropic
susceptibility chi, ``M = chi H``; the interaction is collocated at element centres with the
self term included (see docs/theory.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from . import _core
from ._validate import count as _count
from ._validate import points as _points
from ._validate import rotation as _rotation
from ._validate import scalar as _scalar
from ._validate import vec3 as _vec3

MU0: float = float(_core.MU0)
SolverError = _core.SolverError

__all__ = [
    "MU0", "SolverError", "CuboidMagnet", "SphereMagnet", "BoxConductor", "RectangularCoil",
    "CircularCoil", "SoftBlock", "ElementSet", "MagneticSystem", "MagneticSolution", "d_m",
    "PartialCells", "PrecorrectedFFT",
]


@dataclass(frozen=True)
class PrecorrectedFFT:
    """Accuracy of the precorrected FFT that ``method="fft"`` uses for an ElementSet of
    identical cuboids off any lattice (e.g. particles that have moved): each element is spread
    onto ``stencil``^3 nodes of a grid with ``refine`` cells per element edge, the grid is
    convolved with the cuboid kernel by FFT, and pairs closer than ``near`` element edges get
    the exact tensor. Measured magnetization error against the dense solve, cubes displaced
    by up to 30 % of their spacing (docs/benchmarks.md): the default (4, 1, 4) about 4e-4,
    ``PrecorrectedFFT.accurate()`` (6, 2, 5) about 3e-7."""

    stencil: int = 4
    refine: int = 1
    near: float = 4.0

    def __post_init__(self):
        if int(self.stencil) != self.stencil or not 2 <= self.stencil <= 8:
            raise ValueError(f"invalid stencil = {self.stencil!r}: an integer from 2 to 8 (grid nodes per axis)")
        if int(self.refine) != self.refine or not 1 <= self.refine <= 4:
            raise ValueError(f"invalid refine = {self.refine!r}: an integer from 1 to 4 (grid cells per element edge)")
        _scalar("near", self.near, lo=1.0, hi=20.0)

    @classmethod
    def accurate(cls) -> "PrecorrectedFFT":
        """Settings whose magnetization error is below 1e-6 (measured, docs/benchmarks.md)."""
        return cls(stencil=6, refine=2, near=5.0)

    def _tuple(self) -> tuple:
        return (int(self.stencil), int(self.refine), float(self.near))


@dataclass(frozen=True)
class PartialCells:
    """Accuracy of the fast product ``method="fft"`` uses for a set of boxes that each fit
    inside one cell of a lattice (grouping's partly filled voxels next to its full ones): the
    lattice's FFT with each box spread onto ``stencil`` nodes per axis by weights that keep
    its moments, fields read back by Lagrange interpolation, and the exact tensor for pairs
    closer than ``near`` cells. Measured against dense blocks (docs/benchmarks.md): the
    default (7, 8) within 5e-7 of the dense product on a cut surface layer and 5e-8 in the
    0.5 mm dome's grouped magnetization. ``None`` in its place keeps dense blocks."""

    stencil: int = 7
    near: float = 8.0

    def __post_init__(self):
        if int(self.stencil) != self.stencil or self.stencil not in (3, 5, 7, 9):
            raise ValueError(f"invalid stencil = {self.stencil!r}: 3, 5, 7 or 9 (grid nodes per axis)")
        _scalar("near", self.near, lo=2.0, hi=20.0)
        if self.near < self.stencil - 1:
            raise ValueError(f"invalid near = {self.near!r}: at least stencil - 1 = {self.stencil - 1} cells "
                             "(a stencil wider than the near zone interpolates its closest far pairs poorly)")

    def _tuple(self) -> tuple:
        return (int(self.stencil), float(self.near))


class CuboidMagnet:
    """A permanent cuboid magnet of fixed polarization (linear magnet, recoil permeability 1).

    Give exactly one of:
      - ``polarization``: J vector [T] (global axes);
      - ``remanence`` B_r [T] with a unit ``direction``;
      - ``coercivity`` H_c [A/m] with a unit ``direction`` (B_r = mu0 H_c, the thesis's
        convention: 795775 A/m <-> 1 T).

    ``center`` [m], ``size`` full edge lengths [m], optional ``rotation`` (3x3, local->global).
    """

    def __init__(self, center, size, polarization=None, *, remanence=None, coercivity=None,
                 direction=None, rotation=None, name: str | None = None):
        self.center = _vec3("center", center)
        self.size = _vec3("size", size, positive=True)
        self.rotation = _rotation("rotation", rotation)
        given = [x is not None for x in (polarization, remanence, coercivity)]
        if sum(given) != 1:
            raise ValueError("CuboidMagnet: give exactly one of polarization (T), remanence (T) "
                             "with direction, or coercivity (A/m) with direction")
        if polarization is not None:
            self.polarization = _vec3("polarization", polarization)
        else:
            d = _vec3("direction", direction)
            nd = np.linalg.norm(d)
            if nd == 0:
                raise ValueError(f"invalid direction = {direction!r}: must be non-zero")
            d = d / nd
            if remanence is not None:
                br = _scalar("remanence", remanence)
            else:
                br = MU0 * _scalar("coercivity", coercivity)
            self.polarization = br * d
        self.name = name or "magnet"

    def _add(self, core):
        core.add_cuboid_magnet(self.center, self.size, self.polarization, self.rotation)

    def corners(self) -> np.ndarray:
        s = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5) for k in (-0.5, 0.5)])
        loc = s * self.size
        r = np.eye(3) if self.rotation is None else self.rotation
        return self.center + loc @ r.T


class SphereMagnet:
    """A uniformly magnetized permanent sphere: ``center`` [m], ``radius`` [m],
    ``polarization`` J [T]."""

    def __init__(self, center, radius, polarization, name: str | None = None):
        self.center = _vec3("center", center)
        self.radius = _scalar("radius", radius, lo=0.0, lo_open=True)
        self.polarization = _vec3("polarization", polarization)
        self.name = name or "sphere magnet"

    def _add(self, core):
        core.add_sphere_magnet(self.center, self.radius, self.polarization)


class BoxConductor:
    """A rectangular box carrying uniform ``current_density`` [A/m^2] (global axes)."""

    def __init__(self, center, size, current_density, rotation=None, name: str | None = None):
        self.center = _vec3("center", center)
        self.size = _vec3("size", size, positive=True)
        self.current_density = _vec3("current_density", current_density)
        self.rotation = _rotation("rotation", rotation)
        self.name = name or "conductor"

    def _add(self, core):
        core.add_box_conductor(self.center, self.size, self.current_density, self.rotation)


class _Coil:
    boxes: list[BoxConductor]

    def _add(self, core):
        for b in self.boxes:
            b._add(core)


class RectangularCoil(_Coil):
    """A rectangular coil of box conductors in the local z = 0 plane: inner opening
    ``inner = (lx, ly)`` [m], conductor ``width`` (in-plane) and ``height`` (axial) [m],
    ``current`` [A] total (ampere-turns), counter-clockwise about the local +z axis."""

    def __init__(self, center, inner, width, height, current, rotation=None, name: str | None = None):
        c = _vec3("center", center)
        try:
            inner = tuple(float(v) for v in inner)
        except (TypeError, ValueError):
            raise ValueError(f"invalid inner = {inner!r}: expected the opening (lx, ly) [m]") from None
        if len(inner) != 2:
            raise ValueError(f"invalid inner = {inner!r}: expected the opening (lx, ly) [m], two numbers")
        width = _scalar("width", width, lo=0.0, lo_open=True)
        height = _scalar("height", height, lo=0.0, lo_open=True)
        current = _scalar("current", current)
        rot = _rotation("rotation", rotation)
        cs, ss, rs, js = _core.rectangular_coil_boxes(c, inner, width, height, current, rot)
        self.boxes = [BoxConductor(cs[i], ss[i], js[i], rs[i]) for i in range(len(cs))]
        self.name = name or "rectangular coil"


class CircularCoil(_Coil):
    """A round coil approximated by ``segments`` straight box conductors per layer: mean
    ``radius``, radial ``width``, axial ``height`` [m], ``current`` [A] total, about the local
    +z axis. ``layers`` concentric polygons share the width and the current; the error against
    a round coil falls as 1/segments^2 to a floor ~ (width / (layers radius))^2 / 6."""

    def __init__(self, center, radius, width, height, current, segments: int = 72, layers: int = 1,
                 rotation=None, name: str | None = None):
        c = _vec3("center", center)
        rot = _rotation("rotation", rotation)
        radius = _scalar("radius", radius, lo=0.0, lo_open=True)
        width = _scalar("width", width, lo=0.0, lo_open=True)
        if int(layers) != layers or layers < 1:
            raise ValueError(f"invalid layers = {layers!r}: an integer >= 1")
        layers = int(layers)
        self.boxes = []
        wl = width / layers
        for k in range(layers):
            rk = radius - width / 2 + (k + 0.5) * wl
            cs, ss, rs, js = _core.circular_coil_boxes(c, rk, wl, float(height), float(current) / layers,
                                                       int(segments), rot)
            self.boxes += [BoxConductor(cs[i], ss[i], js[i], rs[i]) for i in range(len(cs))]
        self.name = name or "circular coil"


class SoftBlock:
    """A cuboid of linear soft material (susceptibility ``chi``, mu_r = 1 + chi) split into
    ``cells = (nx, ny, nz)`` equal cells. ``chi`` is one value or an array of shape
    (nx, ny, nz) (index [i, j, k] along x, y, z); cells with chi = 0 are empty, so a block can
    hold any shape built of its cells and still use the lattice (FFT) solver."""

    def __init__(self, center, size, chi, cells=(1, 1, 1), name: str | None = None):
        self.center = _vec3("center", center)
        self.size = _vec3("size", size, positive=True)
        if np.ndim(chi) == 0:
            self.chi = _scalar("chi", chi, lo=-1.0, lo_open=True)
        else:
            self.chi = np.asarray(chi, dtype=np.float64)
        try:
            cells = tuple(int(c) for c in cells)
        except (TypeError, ValueError):
            raise ValueError(f"invalid cells = {cells!r}: expected three positive integers") from None
        if len(cells) != 3 or any(c < 1 for c in cells):
            raise ValueError(f"invalid cells = {cells!r}: expected three integers >= 1")
        self.cells = cells
        if isinstance(self.chi, np.ndarray):
            if self.chi.shape != cells:
                raise ValueError(f"invalid chi: shape {self.chi.shape}, expected a scalar or shape {cells} (cells)")
            bad = ~(np.isfinite(self.chi) & (self.chi > -1))
            if bad.any():
                idx = tuple(int(v) for v in np.argwhere(bad)[0])
                raise ValueError(f"invalid chi{list(idx)} = {self.chi[idx]}: must be finite and > -1")
        self.name = name or "block"

    @property
    def n_elements(self) -> int:
        return self.cells[0] * self.cells[1] * self.cells[2]

    def _add(self, core) -> int:
        chi = np.atleast_1d(np.asarray(self.chi, dtype=np.float64))
        # (nx, ny, nz) indexed [i, j, k] -> x-fastest flat order
        flat = np.ascontiguousarray(chi.transpose(2, 1, 0).ravel()) if chi.ndim == 3 else chi
        return core.add_block(self.name, self.center, self.size, flat, self.cells)


class ElementSet:
    """Arbitrary magnetizable elements, e.g. particles: ``centers`` (n, 3) [m], ``sizes``
    (n, 3) edge lengths or (n,) cube edges / sphere diameters [m], ``chi`` scalar or (n,).
    ``shape`` is "cuboid" or "sphere". Elements of one set may overlap (moving particles do):
    the overlap is counted twice in B, and the interaction stays finite."""

    def __init__(self, centers, sizes, chi, shape: str = "cuboid", name: str | None = None):
        c = np.asarray(centers, dtype=np.float64)
        if c.ndim != 2 or c.shape[1] != 3 or len(c) == 0:
            raise ValueError(f"invalid centers: expected shape (n, 3) with n >= 1, got {c.shape}")
        n = len(c)
        s = np.asarray(sizes, dtype=np.float64)
        if s.ndim == 0 or s.shape == (n,):
            s = np.repeat(np.broadcast_to(s, (n,))[:, None], 3, axis=1)
        if s.shape != (n, 3):
            raise ValueError(f"invalid sizes: expected shape (n, 3) or (n,) with n = {n}, got {s.shape}")
        ch = np.asarray(chi, dtype=np.float64)
        if ch.ndim == 0:
            ch = np.full(n, float(ch))
        if ch.shape != (n,):
            raise ValueError(f"invalid chi: expected a scalar or shape ({n},), got {ch.shape}")
        if shape not in ("cuboid", "sphere"):
            raise ValueError(f"invalid shape = {shape!r}: allowed 'cuboid' or 'sphere'")
        self.centers = np.ascontiguousarray(c)
        self.sizes = np.ascontiguousarray(s)
        self.chi = np.ascontiguousarray(ch)
        self.shape = shape
        self.name = name or "elements"

    @property
    def n_elements(self) -> int:
        return len(self.centers)

    def _add(self, core) -> int:
        return core.add_element_set(self.name, self.centers, self.sizes, self.chi, self.shape)


Source = CuboidMagnet | SphereMagnet | BoxConductor | RectangularCoil | CircularCoil
Body = SoftBlock | ElementSet


class MagneticSystem:
    """Sources, magnetizable bodies and a uniform applied field ``applied_H`` [A/m]."""

    def __init__(self, sources: Sequence = (), bodies: Sequence = (), applied_H=(0.0, 0.0, 0.0)):
        self.sources = list(sources)
        self.bodies = list(bodies)
        for i, s in enumerate(self.sources):
            if not isinstance(s, (CuboidMagnet, SphereMagnet, BoxConductor, RectangularCoil, CircularCoil)):
                raise ValueError(f"invalid sources[{i}] = {type(s).__name__}: expected a magnet, conductor or coil")
        for i, b in enumerate(self.bodies):
            if not isinstance(b, (SoftBlock, ElementSet)):
                raise ValueError(f"invalid bodies[{i}] = {type(b).__name__}: expected SoftBlock or ElementSet")
        self.applied_H = _vec3("applied_H", applied_H)
        if not self.sources and not self.bodies:
            raise ValueError("invalid system: no sources and no bodies; give at least one")
        self._core = _core.System()
        for s in self.sources:
            s._add(self._core)
        if np.any(self.applied_H != 0):
            self._core.add_uniform_field(self.applied_H)
        self._body_index = {}
        for b in self.bodies:
            self._body_index[id(b)] = b._add(self._core)
        self._core.validate()

    @property
    def n_elements(self) -> int:
        return self._core.n_elements

    def check_fast_operator(self, pfft: PrecorrectedFFT | None = None) -> float:
        """Max relative difference between the fast and the dense interaction operator on a
        pseudo-random vector (a self-check; builds the dense matrix, so keep it small).
        ``pfft``: the precorrected FFT's accuracy for off-lattice sets."""
        p = _pfft(pfft)
        return float(self._core.check_fast_operator(p._tuple()))

    def solve(self, method: str = "auto", *, tolerance: float = 1e-10, restart: int = 40,
              max_iterations: int = 3000, voxel: float | None = None, min_particles: int = 1,
              inner: str = "auto", pfft: PrecorrectedFFT | None = None,
              krylov: str = "auto", preconditioner: str = "auto", grouping: str = "bin",
              partial_cells: PartialCells | None = PartialCells()) -> "MagneticSolution":
        """Solves for the element magnetizations. ``method``: "auto" (dense LU up to 1500
        unknowns; above, "fft" when lattice bodies hold at least half the elements or there
        are more than 15000 unknowns, else "dense-gmres"), "dense" (LU up to 1500 unknowns,
        GMRES above), "dense-lu", "dense-gmres", "fft" (matrix-free GMRES: FFT convolution
        inside each SoftBlock, a precorrected FFT inside each ElementSet of at least 512
        identical cuboids with accuracy ``pfft`` (a PrecorrectedFFT), dense blocks between
        bodies), "potential" (bodies of cubic cells of one size on one lattice, SoftBlocks of
        cubes or ElementSets of identical cubes at lattice positions, each cell its own chi >=
        0, solved for the scalar potential of their charges at the cells and surface faces by
        GMRES scaled by each cell's 1 / chi: about 20 iterations at any lattice size and chi
        (about 30 across materials of contrast 100 to 10^4), M from
        the fluxes through the cells' faces, a slightly different discretization from the
        others').
        The iterative solvers stop at relative residual ``tolerance``. ``krylov``
        picks the iterative solver of "fft": "cg" (conjugate gradients on the equations
        divided by chi, symmetric positive definite when all elements share one shape and
        size and chi >= 0), "gmres" (restarted every ``restart`` steps), or "auto" (CG where
        the system qualifies and it converges, else GMRES); the report's "krylov" says which
        ran. ``preconditioner`` (of CG on lattice bodies): "circulant" (each SoftBlock or
        on-lattice set of uniform chi by its optimal circulant, i.e. the lattice's periodic
        response inverted per frequency, plus a coarse space of 6^3 boxes for a SoftBlock),
        "block-jacobi" (each cell's 3x3 self-interaction inverted), or "auto" (the circulant
        from chi 100 up, where it saves iterations; GMRES always uses block Jacobi).
        ``partial_cells`` (a PartialCells, or None for dense blocks): the product of an
        ElementSet of boxes inside the cells of a lattice body, as grouping's partly filled
        voxels are.

        ``method="grouped"`` groups the particles of every ElementSet into voxels of edge
        ``voxel`` [m] (thesis Sec. 2.2.4), drops voxels with fewer than ``min_particles``,
        solves the voxels (with ``inner`` as the method) and interpolates back to the
        particles by quadratic least squares over each voxel's 26 neighbours; SoftBlocks are
        solved as they are. The report adds voxel counts. ``grouping="smooth"`` spreads each
        particle onto the 8 voxels around it by trilinear weights instead (voxel centres at
        (k + 1/2) voxel, fixed in space; every voxel holding material is kept, with the
        effective susceptibility of its fill, laminate across the free surface), solves the
        voxel lattice by FFT and conjugate gradients, and interpolates back by the same
        weights: the answer is continuous in the particle positions (binning jumps when a
        particle crosses a voxel face). It needs every magnetizable body to be an ElementSet;
        ``min_particles`` and ``inner`` do not apply to it."""
        _scalar("tolerance", tolerance, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        restart = _count("restart", restart, lo=1)
        max_iterations = _count("max_iterations", max_iterations, lo=1)
        if method == "grouped":
            if voxel is None:
                raise ValueError("method 'grouped' needs voxel = the voxel edge length in metres")
            v = _scalar("voxel", voxel, lo=0.0, lo_open=True)
            min_particles = _count("min_particles", min_particles, lo=1)
            inner_allowed = ("auto", "dense", "dense-lu", "lu", "dense-gmres", "gmres", "fft", "potential")
            if inner not in inner_allowed:
                raise ValueError(f"invalid inner = {inner!r}: the voxels' method, one of {', '.join(inner_allowed)}")
            if grouping not in ("bin", "smooth"):
                raise ValueError(f"invalid grouping = {grouping!r}: allowed 'bin' (the thesis's) or 'smooth'")
            report, state = self._core.solve_grouped(v, int(min_particles), inner, tolerance, int(restart), int(max_iterations),
                                                     grouping, _partial(partial_cells))
            return MagneticSolution(self, state, dict(report))
        if voxel is not None:
            raise ValueError(f"voxel = {voxel!r} is only used by method 'grouped' (method = {method!r})")
        if grouping != "bin":
            raise ValueError(f"grouping = {grouping!r} is only used by method 'grouped' (method = {method!r})")
        p = _pfft(pfft)
        if krylov not in ("auto", "gmres", "cg"):
            raise ValueError(f"invalid krylov = {krylov!r}: allowed 'auto', 'gmres', 'cg'")
        if preconditioner not in ("auto", "block-jacobi", "circulant"):
            raise ValueError(f"invalid preconditioner = {preconditioner!r}: allowed 'auto', 'block-jacobi', 'circulant'")
        report, state = self._core.solve(method, tolerance, int(restart), int(max_iterations), p._tuple(), krylov,
                                         preconditioner, _partial(partial_cells))
        return MagneticSolution(self, state, dict(report))

    def unsolved(self) -> "MagneticSolution":
        """The fields of the sources alone, every body unmagnetized."""
        return MagneticSolution(self, self._core.unsolved(), {})



def _pfft(p) -> PrecorrectedFFT:
    if p is None:
        return PrecorrectedFFT()
    if not isinstance(p, PrecorrectedFFT):
        raise ValueError(f"invalid pfft = {p!r}: a ferrox.PrecorrectedFFT or None")
    return p


def _partial(p) -> tuple | None:
    if p is None:
        return None
    if not isinstance(p, PartialCells):
        raise ValueError(f"invalid partial_cells = {p!r}: a ferrox.PartialCells or None (dense blocks)")
    return p._tuple()


def d_m(a, b) -> float:
    """D_M of thesis eq. 2.65: 1 - the Pearson correlation of two flattened magnetization
    fields ``a``, ``b`` of shape (n, 3) (0 = identical). Any consistent unit."""
    pa, _ = _points("a", a)
    pb, _ = _points("b", b)
    return float(_core.d_m(pa, pb))


@dataclass
class MagneticSolution:
    """A solved system (an immutable snapshot). Field evaluation anywhere; per-body
    magnetization, force, torque. ``report``: method, iterations, residual, timings."""

    system: MagneticSystem
    state: object
    report: dict = field(default_factory=dict)

    def _body(self, body) -> tuple[int, int, int]:
        idx = self.system._body_index.get(id(body))
        if idx is None:
            raise ValueError(f"invalid body: {getattr(body, 'name', body)!r} is not part of this system")
        a, b = self.system._core.body_ranges[idx]
        return idx, a, b

    def H(self, points) -> np.ndarray:
        """H [A/m] at ``points`` (n, 3) [m] -> (n, 3)."""
        p, single = _points("points", points)
        h = self.state.h(p)
        return h[0] if single else h

    def B(self, points) -> np.ndarray:
        """B [T] at ``points`` (n, 3) [m] -> (n, 3). On a face of a magnet or cell, the mean of
        the two one-sided limits."""
        p, single = _points("points", points)
        b = self.state.b(p)
        return b[0] if single else b

    def gradient(self, points) -> np.ndarray:
        """dH_i/dx_k [A/m^2] at ``points`` -> (n, 3, 3), index [n, i, k]."""
        p, single = _points("points", points)
        g = self.state.gradient(p)
        return g[0] if single else g

    def magnetization(self, body=None) -> np.ndarray:
        """M [A/m] of the body's elements (cells, 3), or of all elements."""
        m = self.state.magnetization()
        if body is None:
            return m
        _, a, b = self._body(body)
        return m[a:b]

    def polarization(self, body=None) -> np.ndarray:
        """J = mu0 M [T] of the body's elements (cells, 3)."""
        return MU0 * self.magnetization(body)

    def element_centers(self, body=None) -> np.ndarray:
        c = self.state.element_centers
        if body is None:
            return c
        _, a, b = self._body(body)
        return c[a:b]

    def element_sizes(self, body=None) -> np.ndarray:
        s = self.state.element_sizes
        if body is None:
            return s
        _, a, b = self._body(body)
        return s[a:b]

    def element_forces(self, body, about=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """Per-element force [N] and torque about ``about`` [N m] on ``body`` from everything
        outside it (Kelvin force mu0 V (M . grad) H_ext at each element centre)."""
        idx, _, _ = self._body(body)
        return self.state.element_wrenches(idx, _vec3("about", about))

    def force(self, body) -> np.ndarray:
        """Net magnetic force [N] on ``body``."""
        f, _ = self.element_forces(body)
        return f.sum(axis=0)

    def torque(self, body, about=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Net magnetic torque [N m] on ``body`` about the point ``about`` [m]."""
        _, t = self.element_forces(body, about)
        return t.sum(axis=0)


def external_sources(sources, applied_H=None, applied_B=None) -> tuple[list, np.ndarray]:
    """Checks a coupling's sources (magnets, conductors, coils) and its uniform applied field
    (``applied_H`` [A/m] or ``applied_B`` [T] = mu0 H, at most one); returns (sources, H)."""
    sources = list(sources)
    for i, src in enumerate(sources):
        if not isinstance(src, (CuboidMagnet, SphereMagnet, BoxConductor, RectangularCoil, CircularCoil)):
            raise ValueError(f"invalid magnetics.sources[{i}] = {type(src).__name__}: expected a magnet, conductor or coil")
    if applied_H is not None and applied_B is not None:
        raise ValueError("give applied_H [A/m] or applied_B [T], not both")
    if applied_H is None and applied_B is None:
        return sources, np.zeros(3)
    if applied_H is not None:
        return sources, _vec3("applied_H", applied_H)
    return sources, _vec3("applied_B", applied_B) / MU0


def core_sources(sources, applied_H) -> "_core.System":
    """A Rust system holding just the sources and the applied field."""
    core = _core.System()
    for src in sources:
        src._add(core)
    if np.any(applied_H != 0):
        core.add_uniform_field(applied_H)
    return core
