"""Full-size validation runs (``make validate``): the suite's checks at sizes too slow for CI.
Writes ``report.json`` and ``report.md`` (and plots) into ``--out``; docs/validation.md
records the figures with date and machine.

    python -m ferrox.validation --out runs/validation
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

import ferrox as fx
from ferrox.io import write_text
from ferrox.plot import line_plot
from ferrox.validation import dem, ferrofluid, fluid
from ferrox.validation import reference as ref


def aharoni():
    rows = []
    for size in [(1, 1, 1), (2, 1, 0.5), (1, 1, 4), (5, 3, 0.2), (0.3, 0.7, 2.5), (10, 10, 1)]:
        exact = ref.aharoni_dz(*(np.asarray(size, float) / 2))
        avg = ref.volume_average_nzz(size, panels=48, order=8)
        rows.append({"size": size, "aharoni_Dz": exact, "ferrox_volume_average": avg, "abs_error": abs(avg - exact)})
    return {"rows": rows, "max_abs_error": max(r["abs_error"] for r in rows)}


def magpylib_fields():
    import magpylib as magpy
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    out = []
    for rotated in (False, True):
        size = np.array([0.01, 0.006, 0.004])
        J = np.array([0.3, -0.5, 1.1])
        R = Rotation.from_euler("xyz", [20, -35, 50], degrees=True) if rotated else Rotation.identity()
        mp = magpy.magnet.Cuboid(polarization=R.inv().apply(J), dimension=size, orientation=R)
        sol = fx.MagneticSystem(sources=[fx.CuboidMagnet((0, 0, 0), size, J, rotation=R.as_matrix())]).unsolved()
        pts = np.vstack([R.apply((rng.random((200_000, 3)) - 0.5) * size), (rng.random((200_000, 3)) - 0.5) * 0.1])
        d = np.abs(sol.B(pts) - mp.getB(pts)).max() / np.abs(J).max()
        out.append({"rotated": rotated, "points": len(pts), "max_abs_diff_B_over_J": float(d)})
    return out


def lattice_sphere(out: Path):
    chi, H0 = 3.0, 1000.0
    exact = 3 * chi / (3 + chi) * H0
    rows = []
    for n in (8, 12, 16, 24, 32, 48, 64, 96):
        blk = fx.SoftBlock((0, 0, 0), (1e-3,) * 3, chi=ref.lattice_sphere_chi(n, chi), cells=(n, n, n))
        t = time.perf_counter()
        sol = fx.MagneticSystem(bodies=[blk], applied_H=(0, 0, H0)).solve("fft", tolerance=1e-10)
        wall = time.perf_counter() - t
        M = sol.magnetization(blk)
        c = sol.element_centers(blk)
        inside = ref.lattice_sphere_chi(n, chi).transpose(2, 1, 0).ravel() > 0
        centre = np.argmin(np.linalg.norm(c, axis=1))
        moment = M[inside, 2].sum() * (1e-3 / n) ** 3 / (np.pi / 6 * 1e-9)
        rows.append({"n": n, "cells_in_sphere": int(inside.sum()), "centre_rel_error": float(M[centre, 2] / exact - 1),
                     "mean_rel_error": float(M[inside, 2].mean() / exact - 1), "moment_per_sphere_volume_rel_error": float(moment / exact - 1),
                     "iterations": sol.report["iterations"], "seconds": wall})
    ns = np.array([r["n"] for r in rows])
    e = np.abs([r["centre_rel_error"] for r in rows])
    order = float(-np.polyfit(np.log(ns), np.log(e), 1)[0])
    line_plot(out / "lattice_sphere_convergence.png", ns, {"|centre error|": e, "|mean error|": np.abs([r["mean_rel_error"] for r in rows])},
              "relative error of M_z", "Staircase sphere (chi 3) in a uniform field", xlabel="cells across the diameter")
    return {"rows": rows, "centre_error_order": order}


def conductors():
    I, a, L = 100.0, 1e-3, 10.0
    wire = fx.MagneticSystem(sources=[fx.BoxConductor((0, 0, 0), (a, a, L), (0, 0, I / a ** 2))]).unsolved()
    long = [{"r_m": r, "rel_error": float(np.linalg.norm(wire.H([r, 0, 0])) / (I / (2 * np.pi * r)) - 1)} for r in (0.002, 0.005, 0.01, 0.03)]
    R, w, h, Ic = 0.02, 0.002, 0.003, 500.0
    zs = [0.0, 0.01, 0.03]
    exact = np.array([ref.round_coil_axis_B(z, R, w, h, Ic) for z in zs])
    circ = []
    for layers in (1, 4, 16):
        for n in (24, 48, 96, 192, 384):
            coil = fx.CircularCoil((0, 0, 0), R, w, h, Ic, segments=n, layers=layers)
            B = fx.MagneticSystem(sources=[coil]).unsolved().B(np.array([[0, 0, z] for z in zs]))[:, 2]
            circ.append({"layers": layers, "segments": n, "max_rel_error": float(np.abs(B / exact - 1).max())})
    rect = []
    for wr in (0.5e-3, 0.2e-3, 0.1e-3):
        coil = fx.RectangularCoil((0, 0, 0), (0.04, 0.02), wr, wr, 10.0)
        B = fx.MagneticSystem(sources=[coil]).unsolved().B([0, 0, 0])[2]
        rect.append({"width_m": wr, "rel_error": float(B / ref.rectangular_loop_centre_B((0.04 + wr) / 2, (0.02 + wr) / 2, 10.0) - 1)})
    return {"long_conductor": long, "circular_coil_axis": circ, "rectangular_coil_centre": rect}


def thesis_check(out: Path):
    from ferrox.cases import thesis_check as case_fn
    from ferrox.fieldcase import build_system
    from ferrox.validation.fem2d import thesis_check_fem

    case = case_fn()
    rows = []
    y = np.linspace(-3e-3, 4e-3, 701)
    away = np.min(np.abs(y[:, None] - np.array([-1e-3, 0.0, 1e-3])[None, :]), axis=1) > 0.1e-3
    for cells in ((30, 5, 1), (60, 10, 1), (120, 20, 1)):
        # the line through the centres of a column of iron cells (half a cell from x = 0)
        x = 0.5 * 6e-3 / cells[0]
        fem = thesis_check_fem(y, x=x, h=0.025e-3, box=0.1)
        case.blocks[0].cells = list(cells)
        system, _, _ = build_system(case)
        sol = system.solve()
        hy = sol.H(np.column_stack([np.full_like(y, x), y, np.zeros_like(y)]))[:, 1]
        err = np.abs(hy - fem)[away] / np.abs(fem).max()
        inside = (y > -0.9e-3) & (y < -0.1e-3)
        rows.append({"cells": cells, "line_x_m": x, "max_error_over_peak": float(err.max()), "mean_error_over_peak": float(err.mean()),
                     "magnet_mean_Hy_mom": float(hy[inside].mean()), "magnet_mean_Hy_fem": float(fem[inside].mean())})
        if cells == (30, 5, 1):
            line_plot(out / "thesis_fig2_8.png", y * 1e3, {"MoM, 150 cells": hy}, "H_y [A/m]", "Thesis Fig. 2.8 analogue",
                      reference={"2-D FEM (scikit-fem, h = 0.025 mm)": (y * 1e3, fem)}, xlabel="y [mm]")
    return rows


def soft_iron():
    import magpylib as magpy
    from magpylib_material_response.demag import apply_demag
    from magpylib_material_response.meshing import mesh_Cuboid

    gap = np.array([[0, 0, 0.0075], [0.008, 0, 0.015], [0.002, -0.003, 0.008]])
    rows = []
    for n in (4, 6, 8, 10, 12, 16, 20, 24, 32):
        magnet = fx.CuboidMagnet((0, 0, 0), (0.01,) * 3, (0, 0, 1.0))
        iron = fx.SoftBlock((0, 0, 0.015), (0.01,) * 3, chi=999.0, cells=(n, n, n))
        t = time.perf_counter()
        sol = fx.MagneticSystem(sources=[magnet], bodies=[iron]).solve(tolerance=1e-10)
        wall = time.perf_counter() - t
        F = sol.force(iron)
        row = {"n": n, "Fz_kelvin_N": float(F[2]), "B_gap_z_T": float(sol.B(gap[0])[2]), "method": sol.report["method"],
               "iterations": sol.report["iterations"], "seconds": wall}
        if n <= 16:
            Fm = ref.maxwell_force(sol, (-0.0075, -0.0075, 0.0075), (0.0075, 0.0075, 0.0225), order=48)
            row["Fz_maxwell_N"] = float(Fm[2])
            row["kelvin_vs_maxwell_rel"] = float(F[2] / Fm[2] - 1)
        if n in (6, 10, 20):
            mm = magpy.magnet.Cuboid(polarization=(0, 0, 1.0), dimension=(0.01,) * 3)
            mm.susceptibility = 0.0
            mesh = mesh_Cuboid(magpy.magnet.Cuboid(polarization=(0, 0, 0), dimension=(0.01,) * 3, position=(0, 0, 0.015)), (n, n, n))
            mesh.susceptibility = 999.0
            # mmr "auto" iterates to solver_tol / 100
            apply_demag(magpy.Collection(mm, mesh), inplace=True, solver="auto", solver_tol=1e-8)
            Bm = magpy.getB([mm, mesh], gap, sumup=True)
            Fr, _ = magpy.getFT(mm, mesh, meshing=1, eps=1e-7)
            row["mmr_max_abs_diff_B_T"] = float(np.abs(sol.B(gap) - Bm).max())
            row["mmr_Fz_rel_diff"] = float(F[2] / Fr[2] - 1)
        rows.append(row)
    # Richardson estimate of the converged force from the two finest (first order)
    f1, f2 = rows[-2]["Fz_kelvin_N"], rows[-1]["Fz_kelvin_N"]
    n1, n2 = rows[-2]["n"], rows[-1]["n"]
    extrapolated = (n2 * f2 - n1 * f1) / (n2 - n1)
    return {"rows": rows, "Fz_richardson_first_order_N": extrapolated}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="runs/validation")
    ap.add_argument("--only", default="", help="comma-separated parts to run")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"date": dt.date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
              "ferrox": fx.__version__}
    parts = [("aharoni", aharoni), ("magpylib_fields", magpylib_fields), ("conductors", conductors),
             ("lattice_sphere", lambda: lattice_sphere(out)), ("thesis_check", lambda: thesis_check(out)),
             ("soft_iron", soft_iron), ("dem_restitution", dem.restitution_vs_resolution),
             ("dem_energy", dem.energy_drift), ("fluid_hydrostatic", fluid.hydrostatic),
             ("fluid_droplets", fluid.droplets), ("fluid_dam_break", fluid.dam_break),
             ("fluid_poiseuille", lambda: fluid.poiseuille(out=out)),
             ("ferrofluid_force", ferrofluid.force), ("ferrofluid_dome", lambda: ferrofluid.dome(out)),
             ("ferrofluid_equilibrium", ferrofluid.equilibrium), ("ferrofluid_hold", lambda: ferrofluid.hold(out)),
             ("ferrofluid_hold_smooth", lambda: ferrofluid.hold(out, grouping="smooth")),
             ("ferrofluid_reuse_ensemble", ferrofluid.reuse_ensemble)]
    only = set(filter(None, a.only.split(",")))
    for name, fn in parts:
        if only and name not in only:
            continue
        t = time.perf_counter()
        report[name] = fn()
        print(f"{name}: done in {time.perf_counter() - t:.1f} s", flush=True)
        write_text(out / "report.json", json.dumps(report, indent=1))
    print(f"report: {(out / 'report.json').resolve()}")


if __name__ == "__main__":
    main()
