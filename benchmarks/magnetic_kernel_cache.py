"""A geometry solved again: the FFT method's kernel (one cuboid tensor per zero-padded cell
and 6 transforms, plus the circulant preconditioner's inverse at high chi) is kept by
geometry, so the second solve of the same SoftBlock skips it. Side by side in one process:
"cold" solves each get a geometry not seen before (the cell size changed in the 12th digit),
"warm" ones repeat the last geometry; interleaved, medians of `--repeats`.

    python benchmarks/magnetic_kernel_cache.py [--cells 20,40,60] [--chi 1,999] [--repeats 3]

Writes benchmarks/results/magnetic_kernel_cache.json and .md.
"""

from __future__ import annotations

import argparse
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np

import ferrox as fx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
from results_table import save  # noqa: E402


def solve(n: int, chi: float, size: float) -> tuple[float, dict]:
    magnet = fx.CuboidMagnet(center=(0, 0, -0.03), size=(0.01,) * 3, polarization=(0, 0, 1.0))
    block = fx.SoftBlock(center=(0, 0, 0), size=(size,) * 3, chi=chi, cells=(n, n, n))
    system = fx.MagneticSystem(sources=[magnet], bodies=[block])
    t = time.perf_counter()
    sol = system.solve("fft", tolerance=1e-8)
    return time.perf_counter() - t, sol.report


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", default="20,40,60")
    ap.add_argument("--chi", default="1,999")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    rows = []
    k = 0
    for n in [int(v) for v in a.cells.split(",")]:
        for chi in [float(v) for v in a.chi.split(",")]:
            cold, warm, rep = [], [], {}
            for _ in range(a.repeats):
                k += 1
                size = 0.02 * (1 + 1e-12 * k)  # a geometry not seen before
                t, rep = solve(n, chi, size)
                cold.append(t)
                t, rep = solve(n, chi, size)
                warm.append(t)
            c, w = float(np.median(cold)), float(np.median(warm))
            rows.append({"cells": n ** 3, "chi": chi, "cold_s": c, "warm_s": w, "saved_s": c - w, "ratio": c / w,
                         "iterations": rep["iterations"], "krylov": rep["krylov"], "cold_all": cold, "warm_all": warm})
            print(rows[-1], flush=True)
    res = {"date": date.today().isoformat(), "rows": rows}
    save("magnetic_kernel_cache", res, f"SoftBlock solved twice, FFT method, residual 1e-8 ({res['date']}; medians of {a.repeats})",
         ["cells", "chi", "solver", "iterations", "first solve s", "again s", "saved s", "x faster"],
         [[f"{r['cells']}", f"{r['chi']:g}", f"{r['krylov']}", f"{r['iterations']}", f"{r['cold_s']:.3f}", f"{r['warm_s']:.3f}",
           f"{r['saved_s']:.3f}", f"{r['ratio']:.2f}"] for r in rows])

if __name__ == "__main__":
    main()
