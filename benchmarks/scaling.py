"""Scaling of the soft-iron problem (chi 999 cube above a 1 T cube magnet) with the number of
cells, side by side: ferrox FFT-GMRES, ferrox dense GMRES, ferrox grouping (the cube given as
particles, 2 x 2 x 2 per voxel), and magpylib-material-response's FFT + GMRES, each as far as
it goes within a time cap. One fresh process per point (peak RSS is per process); one run per
point for the large sizes. Writes benchmarks/results/scaling.{json,md,png}.

    python benchmarks/scaling.py [--cap 300]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from run_all import peer_python  # noqa: E402

SERIES = [
    ("ferrox", "fft", [10, 16, 20, 32, 40, 64, 100]),
    ("ferrox", "dense-gmres", [10, 16, 20]),
    ("ferrox", "grouped", [10, 20, 32, 40, 64, 100]),
    ("mmr", "auto", [10, 16, 20, 32, 40, 64]),
]


def point(py, impl, solver, n, cap):
    cmd = [py, str(HERE / "runner.py"), "--impl", impl, "--case", "scaling", "--n", str(n), "--solver", solver,
           "--repeats", "3" if n <= 20 else "1"]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=cap, env=dict(os.environ, PYTHONPATH=""))
    except subprocess.TimeoutExpired:
        return {"impl": impl, "solver": solver, "n": n, "error": f"over the {cap} s cap"}
    if r.returncode != 0:
        return {"impl": impl, "solver": solver, "n": n, "error": (r.stderr.strip().splitlines() or ["failed"])[-1][:200]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cap", type=float, default=300.0)
    a = ap.parse_args()
    peer = peer_python()
    rows = []
    for impl, solver, ns in SERIES:
        py = sys.executable if impl == "ferrox" else peer
        for n in ns:
            r = point(py, impl, solver, n, a.cap)
            rows.append(r)
            print(json.dumps({k: r.get(k) for k in ("impl", "solver", "n", "median_s", "peak_rss_MiB", "error")}), flush=True)
            if "error" in r:
                break  # as far as it goes
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "scaling.json").write_text(json.dumps(rows, indent=1))
    lines = ["| cells | " + " | ".join(f"{i} {s} [s] / [MiB]" for i, s, _ in SERIES) + " |",
             "|---|" + "---|" * len(SERIES)]
    ns = sorted({r["n"] for r in rows})
    for n in ns:
        cells = []
        for impl, solver, _ in SERIES:
            r = next((x for x in rows if x["impl"] == impl and x["solver"] == solver and x["n"] == n), None)
            if r is None:
                cells.append("")
            elif "error" in r:
                cells.append(r["error"])
            else:
                cells.append(f"{r['median_s']:.3g} / {r['peak_rss_MiB']:.0f}")
        lines.append(f"| {n}^3 = {n ** 3} | " + " | ".join(cells) + " |")
    (HERE / "results" / "scaling.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for impl, solver, _ in SERIES:
        pts = [(r["n"] ** 3, r["median_s"], r["peak_rss_MiB"]) for r in rows
               if r["impl"] == impl and r["solver"] == solver and "median_s" in r]
        if pts:
            x, t, m = zip(*pts)
            ax[0].loglog(x, t, "o-", label=f"{impl} {solver}")
            ax[1].loglog(x, m, "o-", label=f"{impl} {solver}")
    ax[0].set_xlabel("cells")
    ax[0].set_ylabel("setup + solve [s]")
    ax[1].set_xlabel("cells")
    ax[1].set_ylabel("peak RSS [MiB]")
    for x in ax:
        x.grid(alpha=0.3, which="both")
        x.legend()
    fig.suptitle("Soft iron (chi 999) above a 1 T magnet: scaling, 2 cores")
    fig.tight_layout()
    fig.savefig(HERE / "results" / "scaling.png", dpi=120)


if __name__ == "__main__":
    main()
