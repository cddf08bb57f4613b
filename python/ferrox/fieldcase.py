"""Runs a magnetostatic case (``ferrox field CASE.toml``): builds the system, solves it,
samples the field on the case's lines and planes, and writes CSV, VTK and PNG files into a run
folder."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from . import magnetics as mg
from .config import FieldCase
from .io import write_csv, write_cuboids_vtu, write_points_vtp, write_text
from .plot import line_plot, plane_map

_COMPONENTS = {"Bx": ("B", 0), "By": ("B", 1), "Bz": ("B", 2), "Hx": ("H", 0), "Hy": ("H", 1), "Hz": ("H", 2),
               "|B|": ("B", None), "|H|": ("H", None)}


def _component(name: str, B: np.ndarray, H: np.ndarray) -> np.ndarray:
    if name not in _COMPONENTS:
        raise ValueError(f"invalid plot component {name!r}: allowed {', '.join(_COMPONENTS)}")
    which, idx = _COMPONENTS[name]
    a = B if which == "B" else H
    return np.linalg.norm(a, axis=1) if idx is None else a[:, idx]


def sources_from_specs(magnets, conductors, coils, dz: float = 0.0) -> list:
    """Source objects of magnet, conductor and coil specs; magnets moved by ``dz`` along z."""
    sources: list = []
    for m in magnets:
        sources.append(mg.CuboidMagnet([m.center[0], m.center[1], m.center[2] + dz], m.size, m.polarization,
                                       remanence=m.remanence, coercivity=m.coercivity, direction=m.direction,
                                       name=m.name))
    for c in conductors:
        sources.append(mg.BoxConductor(c.center, c.size, c.current_density, name=c.name))
    for c in coils:
        if c.kind == "circular":
            sources.append(mg.CircularCoil(c.center, c.radius, c.width, c.height, c.current, c.segments, name=c.name))
        else:
            sources.append(mg.RectangularCoil(c.center, c.inner, c.width, c.height, c.current, name=c.name))
    return sources


def build_system(case: FieldCase) -> tuple[mg.MagneticSystem, list, list]:
    sources = sources_from_specs(case.magnets, case.conductors, case.coils)
    bodies = [mg.SoftBlock(b.center, b.size, b.chi, b.cells, name=b.name) for b in case.blocks]
    bodies += [_element_set(e, Path(case.base_dir)) for e in case.element_sets]
    return mg.MagneticSystem(sources=sources, bodies=bodies, applied_H=case.applied_H), sources, bodies


def _element_set(spec, base: Path) -> mg.ElementSet:
    if spec.file is None:
        return mg.ElementSet(np.array(spec.centers), np.array(spec.sizes), np.array(spec.chi), shape=spec.shape, name=spec.name)
    path = (base / spec.file).resolve()
    if not path.exists():
        raise ValueError(f"invalid element_sets '{spec.name}' file = {spec.file!r}: not found at {path}")
    if path.suffix == ".npz":
        try:
            with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
                arrays = {k: np.asarray(z[k]) for k in z.files}
        except Exception as e:  # noqa: BLE001 - every way of failing to read it is one answer
            raise ValueError(f"invalid element_sets '{spec.name}' file = {spec.file!r}: cannot be read as .npz "
                             f"({type(e).__name__}: {e})") from None
        missing = {"centers", "sizes", "chi"} - set(arrays)
        if missing:
            raise ValueError(f"invalid element_sets '{spec.name}' file = {spec.file!r}: lacks arrays {sorted(missing)}")
        return mg.ElementSet(arrays["centers"], arrays["sizes"], arrays["chi"], shape=spec.shape, name=spec.name)
    table = np.genfromtxt(path, delimiter=",", names=True)
    need = {"x_m", "y_m", "z_m", "size_m"}
    if table.dtype.names is None or not need <= set(table.dtype.names):
        raise ValueError(f"invalid element_sets '{spec.name}' file = {spec.file!r}: needs columns {sorted(need)} (and chi)")
    table = np.atleast_1d(table)
    # genfromtxt reads a field that is not a number as NaN: name the cell
    for col in table.dtype.names:
        bad = np.flatnonzero(~np.isfinite(table[col]))
        if len(bad):
            raise ValueError(f"invalid element_sets '{spec.name}' file = {spec.file!r}: column {col!r} row {int(bad[0]) + 1} "
                             "is not a finite number")
    chi = table["chi"] if "chi" in table.dtype.names else spec.chi
    if chi is None:
        raise ValueError(f"invalid element_sets '{spec.name}': no chi column in {spec.file!r} and no chi given")
    centers = np.column_stack([table["x_m"], table["y_m"], table["z_m"]])
    return mg.ElementSet(centers, table["size_m"], chi, shape=spec.shape, name=spec.name)


@dataclass
class FieldRun:
    out: Path
    files: list[Path] = field(default_factory=list)
    report: dict = field(default_factory=dict)
    solution: mg.MagneticSolution | None = None


def run_field_case(case: FieldCase, out: str | Path, echo=print) -> FieldRun:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    run = FieldRun(out)
    lines: list[str] = []

    def log(msg: str):
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S")
        lines.append(f"{stamp} {msg}")
        echo(msg)

    # the run folder gets the case as resolved (overrides applied, defaults filled in)
    write_text(out / "case.resolved.toml", tomli_w.dumps(case.model_dump(exclude_none=True, exclude={"base_dir"})))
    run.files.append(out / "case.resolved.toml")
    t0 = time.perf_counter()
    system, sources, bodies = build_system(case)
    sol = system.solve(case.solver.method, tolerance=case.solver.tolerance, restart=case.solver.restart,
                       max_iterations=case.solver.max_iterations) if bodies else system.unsolved()
    run.report = dict(sol.report)
    run.report["elements"] = system.n_elements
    run.report["wall_seconds_solve"] = time.perf_counter() - t0
    log(f"solved {system.n_elements} elements: {json.dumps(sol.report)}")
    run.solution = sol

    # elements with their magnetization, and the magnets, as VTK
    if bodies:
        J = sol.polarization()
        run.files.append(write_cuboids_vtu(out / "elements.vtu", sol.element_centers(), sol.element_sizes(),
                                           {"J_T": J, "M_A_per_m": J / mg.MU0}))
    mags = [s for s in sources if isinstance(s, mg.CuboidMagnet)]
    if mags:
        rots = np.array([np.eye(3) if m.rotation is None else m.rotation for m in mags])
        run.files.append(write_cuboids_vtu(out / "magnets.vtu", np.array([m.center for m in mags]),
                                           np.array([m.size for m in mags]),
                                           {"J_T": np.array([m.polarization for m in mags])}, rotations=rots))
    summary = {"report": run.report, "bodies": {}}
    for b in bodies:
        f = sol.force(b)
        pivot = b.center if isinstance(b, mg.SoftBlock) else b.centers.mean(axis=0)
        t = sol.torque(b, about=pivot)
        summary["bodies"][b.name] = {"force_N": f.tolist(), "torque_N_m_about_centroid": t.tolist(),
                                     "mean_J_T": sol.polarization(b).mean(axis=0).tolist()}
        log(f"body {b.name!r}: force {f} N, torque about its centroid {t} N m")

    for ln in case.lines:
        a, b = np.array(ln.start), np.array(ln.end)
        s = np.linspace(0.0, 1.0, ln.points)
        pts = a + s[:, None] * (b - a)
        B, H = sol.B(pts), sol.H(pts)
        dist = s * np.linalg.norm(b - a)
        cols = {"s_m": dist, "x_m": pts[:, 0], "y_m": pts[:, 1], "z_m": pts[:, 2],
                "Bx_T": B[:, 0], "By_T": B[:, 1], "Bz_T": B[:, 2],
                "Hx_A_per_m": H[:, 0], "Hy_A_per_m": H[:, 1], "Hz_A_per_m": H[:, 2]}
        run.files.append(write_csv(out / f"line_{ln.name}.csv", cols))
        hs = {c: _component(c, B, H) for c in ln.plot if c.startswith("H") or c == "|H|"}
        bs = {c: _component(c, B, H) for c in ln.plot if c.startswith("B") or c == "|B|"}
        if hs:
            run.files.append(line_plot(out / f"line_{ln.name}_H.png", dist * 1e3, hs, "H [A/m]",
                                       f"{case.title}: H along {ln.name}"))
        if bs:
            run.files.append(line_plot(out / f"line_{ln.name}_B.png", dist * 1e3, bs, "B [T]",
                                       f"{case.title}: B along {ln.name}"))
    for pl in case.planes:
        o, u, v = (np.array(x) for x in (pl.origin, pl.u, pl.v))
        nu, nv = pl.shape
        su, sv = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="xy")
        pts = o + su.reshape(-1, 1) * u + sv.reshape(-1, 1) * v
        B, H = sol.B(pts), sol.H(pts)
        cols = {"x_m": pts[:, 0], "y_m": pts[:, 1], "z_m": pts[:, 2],
                "Bx_T": B[:, 0], "By_T": B[:, 1], "Bz_T": B[:, 2],
                "Hx_A_per_m": H[:, 0], "Hy_A_per_m": H[:, 1], "Hz_A_per_m": H[:, 2]}
        run.files.append(write_csv(out / f"plane_{pl.name}.csv", cols))
        run.files.append(write_points_vtp(out / f"plane_{pl.name}.vtu", pts, {"B_T": B, "H_A_per_m": H}))
        val = _component(pl.plot, B, H).reshape(nv, nu)
        unit = "T" if pl.plot.startswith(("B", "|B")) else "A/m"
        run.files.append(plane_map(out / f"plane_{pl.name}.png", su[0] * np.linalg.norm(u) * 1e3,
                                   sv[:, 0] * np.linalg.norm(v) * 1e3, val, f"{pl.plot} [{unit}]",
                                   f"{case.title}: {pl.plot} on {pl.name}"))
    run.files.append(write_text(out / "summary.json", json.dumps(summary, indent=2)))
    log(f"wrote {len(run.files) + 1} files")
    run.files.append(write_text(out / "log.txt", "\n".join(lines) + "\n"))
    return run
