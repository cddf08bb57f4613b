"""The potential form (`method="potential"`) against the cell-constant FFT solver
(`method="fft"`: CG with the circulant + coarse preconditioner at chi >= 100) on the soft-iron
problem: a cube of n^3 cells 5 mm above a 10 mm cube magnet of 1 T, residual 1e-8. Each
(n, method) runs in its own process (for its peak memory): one cold solve (kernel tables and
spectra computed) and then `--repeat` warm ones (the kernel cache holds them), the median of
the warm ones reported. Prints a Markdown table for docs/benchmarks.md and writes
benchmarks/results/magnetic_potential.json.

    python benchmarks/magnetic_potential.py [--n 10,20,30,40,50] [--chi 999] [--repeat 3]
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


def one(n: int, chi: float, method: str, repeat: int) -> dict:
    import ferrox as fx

    magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01,) * 3, polarization=(0, 0, 1.0))
    iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01,) * 3, chi=chi, cells=(n, n, n))
    system = fx.MagneticSystem(sources=[magnet], bodies=[iron])
    times, reports = [], []
    for _ in range(1 + repeat):
        t = time.perf_counter()
        sol = system.solve(method, tolerance=1e-8)
        times.append(time.perf_counter() - t)
        reports.append(sol.report)
    m = sol.magnetization()
    return {"n": n, "chi": chi, "method": method, "cold_s": times[0], "warm_s": statistics.median(times[1:]),
            "iterations": reports[-1]["iterations"], "krylov": reports[-1]["krylov"],
            "mean_Mz_kA_per_m": float(m[:, 2].mean() / 1e3),
            "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", default="10,20,30,40,50")
    ap.add_argument("--chi", type=float, default=999.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--one", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        n, method = a.one.split(":")
        print(json.dumps(one(int(n), a.chi, method, a.repeat)))
        return
    rows = []
    for n in (int(v) for v in a.n.split(",")):
        for method in METHODS:
            out = subprocess.run([sys.executable, __file__, "--one", f"{n}:{method}", "--chi", str(a.chi), "--repeat", str(a.repeat)],
                                 check=True, capture_output=True, text=True).stdout
            row = json.loads(out.strip().splitlines()[-1])
            print(json.dumps(row), flush=True)
            rows.append(row)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "magnetic_potential.json").write_text(json.dumps(rows, indent=1))
    print("| cells | chi | fft: it. | cold / warm [s] | peak [MiB] | mean M_z [kA/m] "
          "| potential: it. | cold / warm [s] | peak [MiB] | mean M_z [kA/m] | warm time ratio fft / potential |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    by = {(r["n"], r["method"]): r for r in rows}
    for n in sorted({r["n"] for r in rows}):
        f, p = by[(n, "fft")], by[(n, "potential")]
        cols = []
        for r in (f, p):
            cols += [str(r["iterations"]), f"{r['cold_s']:.3g} / {r['warm_s']:.3g}", f"{r['peak_rss_MiB']:.0f}", f"{r['mean_Mz_kA_per_m']:.3f}"]
        print(f"| {n}^3 | {a.chi:g} | " + " | ".join(cols) + f" | {f['warm_s'] / p['warm_s']:.2f} |")


if __name__ == "__main__":
    main()
