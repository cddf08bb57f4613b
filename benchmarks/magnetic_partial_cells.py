"""Grouped magnetic solve of the ferrofluid dome (thesis Sec. 3.2): the partly filled voxels
(free surface, round rim) by the partial-cell FFT against stored dense blocks, side by side
in one run. The dome's 0.5 mm fluid particles (about 201,000) at rest in their cylinder, the
case's cube magnet (J = 0.5 T), chi 0.5, 2 mm voxels, relative residual 1e-8; each setting
solved `--repeats` times in turn (interleaved, this machine is noisy), medians reported, with
the magnetization's max difference from the dense-block solve (relative to its max) and D_M.

    python benchmarks/magnetic_partial_cells.py [--spacing 5e-4] [--voxel 2e-3] [--repeats 3]

Writes benchmarks/results/magnetic_partial_cells.json and .md.
"""

from __future__ import annotations

import argparse
import sys
import platform
import time
from datetime import date
from pathlib import Path

import numpy as np

import ferrox as fx
from ferrox.config import load_case
from ferrox.fluidcase import build

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
from results_table import save  # noqa: E402
SETTINGS = [None, (7, 6.0), (7, 8.0), (5, 8.0), (7, 10.0)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--spacing", type=float, default=5e-4)
    ap.add_argument("--voxel", type=float, default=2e-3)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    case = load_case(ROOT / "cases" / "ferrofluid_dome.toml", [f"fluid.spacing={a.spacing}"])
    x, _, _ = build(case)
    mag = case.magnetics.magnets[0]
    magnet = fx.CuboidMagnet(center=tuple(mag.center), size=tuple(mag.size), polarization=tuple(mag.polarization))
    fluid = fx.ElementSet(x, a.spacing, case.magnetics.mu_r - 1.0)
    system = fx.MagneticSystem(sources=[magnet], bodies=[fluid])
    times = {s: [] for s in SETTINGS}
    out = {}
    for _ in range(a.repeats):
        for s in SETTINGS:
            pc = None if s is None else fx.PartialCells(stencil=s[0], near=s[1])
            t = time.perf_counter()
            sol = system.solve("grouped", voxel=a.voxel, tolerance=1e-8, partial_cells=pc)
            times[s].append(time.perf_counter() - t)
            out[s] = (sol.magnetization(fluid), sol.report)
    ref = out[None][0]
    rows = []
    for s in SETTINGS:
        m, rep = out[s]
        rows.append({
            "partial_cells": "dense blocks" if s is None else f"stencil {s[0]}, near {s[1]:g}",
            "seconds": float(np.median(times[s])), "seconds_all": times[s],
            "assembly_s": rep["assembly_seconds"], "solve_s": rep["solve_seconds"], "iterations": rep["iterations"],
            "max_rel_diff": float(np.abs(m - ref).max() / np.abs(ref).max()), "D_M": fx.d_m(ref, m),
        })
    base = rows[0]["seconds"]
    res = {"date": date.today().isoformat(), "machine": f"{platform.processor() or platform.machine()}",
           "particles": len(x), "voxels": out[None][1]["voxels"], "spacing_m": a.spacing, "voxel_m": a.voxel, "rows": rows}
    save("magnetic_partial_cells", res,
         f"Grouped dome solve, {len(x)} particles, {res['voxels']} voxels of {a.voxel * 1e3:g} mm ({res['date']})",
         ["partly filled voxels", "s (median)", "x faster", "assembly s", "solve s", "iterations", "max rel diff", "D_M"],
         [[f"{r['partial_cells']}", f"{r['seconds']:.3f}", f"{base / r['seconds']:.1f}", f"{r['assembly_s']:.3f}",
           f"{r['solve_s']:.3f}", f"{r['iterations']}", f"{r['max_rel_diff']:.1e}", f"{r['D_M']:.1e}"] for r in rows])

if __name__ == "__main__":
    main()
