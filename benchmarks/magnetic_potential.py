"""The potential form (`method="potential"`) against the cell-constant FFT solver
(`method="fft"`: CG with the circulant + coarse preconditioner at chi >= 100) on the soft-iron
problem: a cube of n^3 cells 5 mm above a 10 mm cube magnet of 1 T (or, `--sphere`, the
voxel ball of the cells whose centres lie within 5 mm of the cube's centre, an ElementSet of
cubes at lattice positions: a steel ball), residual 1e-8. Each
(n, method) runs in its own process (for its peak memory): one cold solve (kernel tables and
spectra computed) and then `--repeat` warm ones (the kernel cache holds them), the median of
the warm ones reported. Prints a Markdown table for docs/benchmarks.md and writes
benchmarks/results/magnetic_potential.json.

    python benchmarks/magnetic_potential.py [--n 10,20,30,40,50] [--chi 999] [--repeat 3] [--sphere]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
METHODS = ["fft", "potential"]


def one(n: int, chi: float, method: str, repeat: int, sphere: bool) -> dict:
    import numpy as np

    import ferrox as fx

    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01,) * 3, polarization=(0, 0, 1.0))
    if sphere:
        h = 0.01 / n
        g = (np.arange(n) + 0.5) * h - 0.005
        c = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        c = c[np.linalg.norm(c, axis=1) <= 0.005] + (0, 0, 0.015)
        iron = fx.ElementSet(centers=c, sizes=np.full(len(c), h), chi=chi)
    else:
        iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01,) * 3, chi=chi, cells=(n, n, n))
    system = fx.MagneticSystem(sources=[magnet], bodies=[iron])
    times, reports = [], []
    for _ in range(1 + repeat):
        t = time.perf_counter()
        sol = system.solve(method, tolerance=1e-8)
        times.append(time.perf_counter() - t)
        reports.append(sol.report)
    m = sol.magnetization()
    return {"n": n, "cells": int(m.shape[0]), "chi": chi, "method": method, "cold_s": times[0], "warm_s": statistics.median(times[1:]),
            "iterations": reports[-1]["iterations"], "krylov": reports[-1]["krylov"],
            "mean_Mz_kA_per_m": float(m[:, 2].mean() / 1e3),
            "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", default="10,20,30,40,50")
    ap.add_argument("--chi", type=float, default=999.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sphere", action="store_true")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        n, method = a.one.split(":")
        print(json.dumps(one(int(n), a.chi, method, a.repeat, a.sphere)))
        return
    rows = []
    for n in (int(v) for v in a.n.split(",")):
        for method in METHODS:
            out = subprocess.run([sys.executable, __file__, "--one", f"{n}:{method}", "--chi", str(a.chi), "--repeat", str(a.repeat)]
                                 + (["--sphere"] if a.sphere else []),
                                 check=True, capture_output=True, text=True).stdout
            row = json.loads(out.strip().splitlines()[-1])
            print(json.dumps(row), flush=True)
            rows.append(row)
    (HERE / "results").mkdir(exist_ok=True)
    name = "magnetic_potential_sphere.json" if a.sphere else "magnetic_potential.json"
    (HERE / "results" / name).write_text(json.dumps(rows, indent=1))
    print("| cells | chi | fft: it. | cold / warm [s] | peak [MiB] | mean M_z [kA/m] "
          "| potential: it. | cold / warm [s] | peak [MiB] | mean M_z [kA/m] | warm time ratio fft / potential |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    by = {(r["n"], r["method"]): r for r in rows}
    for n in sorted({r["n"] for r in rows}):
        f, p = by[(n, "fft")], by[(n, "potential")]
        cols = []
        for r in (f, p):
            cols += [str(r["iterations"]), f"{r['cold_s']:.3g} / {r['warm_s']:.3g}", f"{r['peak_rss_MiB']:.0f}", f"{r['mean_Mz_kA_per_m']:.3f}"]
        print(f"| {f['cells']} ({n}^3 lattice) | {a.chi:g} | " + " | ".join(cols) + f" | {f['warm_s'] / p['warm_s']:.2f} |")


if __name__ == "__main__":
    main()
