"""Scaling of the soft-iron problem (chi 999 cube above a 1 T cube magnet) with the number of
cells, side by side: ferrox FFT (conjugate gradients on the symmetric form), the same FFT
operator with restarted GMRES, ferrox's potential form (`method="potential"`), ferrox dense GMRES, ferrox grouping (the cube given as
particles, 2 x 2 x 2 per voxel), and magpylib-material-response's FFT + GMRES, each as far as
it goes within a time cap. One fresh process per point (peak RSS is per process); one run per
point for the large sizes. Writes benchmarks/results/scaling.{json,md,png}.

    python benchmarks/scaling.py [--cap 300]
    python benchmarks/scaling.py --target-rows   # issue 3's 27k / 64k / 125k rows only
    python benchmarks/scaling.py --sizes 100     # re-run these sizes only, merged into scaling.json
    python benchmarks/scaling.py --series ferrox:potential   # one series only, merged likewise

`--target-rows`: ferrox FFT (CG), ferrox's potential form (`method="potential"`) and
magpylib-material-response at 30^3, 40^3 and 50^3 cells, interleaved in one run (ferrox medians of 3 in its process, the peer one run per
size, as each takes one to two minutes); writes benchmarks/results/scaling_targets.{json,md}.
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
    ("ferrox", "fft-gmres", [10, 16, 20, 32, 40, 64, 100]),
    ("ferrox", "potential", [10, 16, 20, 32, 40, 64, 100]),
    ("ferrox", "dense-gmres", [10, 16, 20]),
    ("ferrox", "grouped", [10, 20, 32, 40, 64, 100]),
    ("mmr", "auto", [10, 16, 20, 32, 40, 64]),
]


def point(py, impl, solver, n, cap, repeats=None):
    repeats = repeats if repeats is not None else (3 if n <= 20 else 1)
    cmd = [py, str(HERE / "runner.py"), "--impl", impl, "--case", "scaling", "--n", str(n), "--solver", solver,
           "--repeats", str(repeats)]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=cap, env=dict(os.environ, PYTHONPATH=""))
    except subprocess.TimeoutExpired:
        return {"impl": impl, "solver": solver, "n": n, "error": f"over the {cap} s cap"}
    if r.returncode != 0:
        return {"impl": impl, "solver": solver, "n": n, "error": (r.stderr.strip().splitlines() or ["failed"])[-1][:200]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def target_rows(peer, cap):
    rows = []
    for n in (30, 40, 50):
        fx = point(sys.executable, "ferrox", "fft", n, cap, repeats=3)
        fp = point(sys.executable, "ferrox", "potential", n, cap, repeats=3)
        mm = point(peer, "mmr", "auto", n, cap, repeats=1)
        row = {"n": n, "ferrox": fx, "ferrox_potential": fp, "mmr": mm}
        if "median_s" in fx and "median_s" in mm:
            row["ratio"] = mm["median_s"] / fx["median_s"]
            row["dBz"] = abs(fx["answer"]["B_gap_T"][0][2] - mm["answer"]["B_gap_T"][0][2])
        if "median_s" in fp and "median_s" in mm:
            row["ratio_potential"] = mm["median_s"] / fp["median_s"]
            row["dBz_potential"] = abs(fp["answer"]["B_gap_T"][0][2] - mm["answer"]["B_gap_T"][0][2])
        rows.append(row)
        print(json.dumps({"n": n, "ferrox_s": fx.get("median_s"), "ferrox_potential_s": fp.get("median_s"), "mmr_s": mm.get("median_s"),
                          "ratio": row.get("ratio"), "ratio_potential": row.get("ratio_potential")}), flush=True)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "scaling_targets.json").write_text(json.dumps(rows, indent=1))
    lines = ["| cells | ferrox FFT [s] / [MiB] (solver, iterations) | ferrox potential [s] / [MiB] (iterations) "
             "| mmr FFT+GMRES [s] / [MiB] | ratio mmr / FFT | ratio mmr / potential "
             "| abs. difference in B_z(gap) to mmr [T]: FFT / potential |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        fx, fp, mm = r["ferrox"], r["ferrox_potential"], r["mmr"]
        f = (f"{fx['median_s']:.3g} / {fx['peak_rss_MiB']:.0f} ({fx['answer'].get('krylov')}, {fx['answer'].get('iterations')})"
             if "median_s" in fx else fx["error"])
        q = (f"{fp['median_s']:.3g} / {fp['peak_rss_MiB']:.0f} ({fp['answer'].get('iterations')})" if "median_s" in fp else fp["error"])
        m = f"{mm['median_s']:.3g} / {mm['peak_rss_MiB']:.0f}" if "median_s" in mm else mm["error"]
        lines.append(f"| {r['n']}^3 = {r['n'] ** 3} | {f} | {q} | {m} | {r.get('ratio', float('nan')):.1f}x "
                     f"| {r.get('ratio_potential', float('nan')):.1f}x | {r.get('dBz', float('nan')):.1e} / {r.get('dBz_potential', float('nan')):.1e} |")
    (HERE / "results" / "scaling_targets.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cap", type=float, default=300.0)
    ap.add_argument("--target-rows", action="store_true")
    ap.add_argument("--sizes", default=None, help="comma-separated n: re-run only these points of each series "
                    "(skipping a series that already failed at a smaller n) and merge them into scaling.json")
    ap.add_argument("--series", default=None, help="comma-separated impl:solver (e.g. ferrox:potential): run only "
                    "these series and merge them into scaling.json")
    a = ap.parse_args()
    peer = peer_python()
    if a.target_rows:
        return target_rows(peer, a.cap)
    only = None if a.sizes is None else {int(s) for s in a.sizes.split(",")}
    series = None if a.series is None else {tuple(x.split(":")) for x in a.series.split(",")}
    merge = only is not None or series is not None
    old = json.loads((HERE / "results" / "scaling.json").read_text()) if merge else []
    redo = lambda r: (only is None or r["n"] in only) and (series is None or (r["impl"], r["solver"]) in series)  # noqa: E731
    rows = [r for r in old if not redo(r)] if merge else []
    for impl, solver, ns in SERIES:
        if series is not None and (impl, solver) not in series:
            continue
        py = sys.executable if impl == "ferrox" else peer
        failed_below = lambda n: any(r["impl"] == impl and r["solver"] == solver and r["n"] < n and "error" in r for r in rows)  # noqa: E731
        for n in ns:
            if only is not None and (n not in only or failed_below(n)):
                continue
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
