"""Time per WLSM fluid step and its split (stencils, surface, assembly, pressure solve, update)
at several sizes: a dam-break column (a wide, 2a tall) in a tank, the flow's first steps.
Each size runs in its own process (peak memory from getrusage); medians over the steps.

    python benchmarks/fluid_step.py [--sizes 1e4,1e5,3.6e5] [--steps 5] [--preconditioners jacobi,amg,ssor]

Each size runs once per pressure preconditioner (Jacobi, smoothed-aggregation multigrid, block SSOR),
one after the other, so the rows of a size compare on the same machine state.

Writes benchmarks/results/fluid_step.json and .md.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from each_in_process import run_each  # noqa: E402


def one(n_fluid: float, steps: int, preconditioner: str = "jacobi") -> dict:
    import numpy as np

    import ferrox as fx
    from ferrox.validation.fluid import dam_break_setup
    # column of n_per_a x 2 n_per_a x w with w = n_per_a / 2: n = n_per_a^3
    n_per_a = max(4, int(round(n_fluid ** (1 / 3))))
    fluid, walls, h = dam_break_setup(0.05715, n_per_a, max(2, n_per_a // 2))
    sim = fx.FluidSimulation(fluid, walls, spacing=h, dt=2e-4, pressure_preconditioner=preconditioner)
    per, split = [], []
    keys = ["stencils", "surface", "assembly", "pressure_solve", "update"]
    last = sim.timings()
    for _ in range(steps):
        t = time.perf_counter()
        sim.run(steps=1)
        per.append(time.perf_counter() - t)
        now = sim.timings()
        split.append({k: now[k] - last[k] for k in keys} | {"its": now["pressure_iterations"] - last["pressure_iterations"]})
        last = now
    med = lambda v: float(np.median(v))  # noqa: E731
    return {"fluid": len(fluid), "walls": len(walls), "steps": steps, "preconditioner": preconditioner, "s_per_step": med(per),
            **{f"{k}_s": med([s[k] for s in split]) for k in keys},
            "pressure_iterations": med([s["its"] for s in split]),
            "mean_neighbours": sim.last_report()["mean_neighbours"],
            "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1e4,1e5,3.6e5")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--one", type=float, default=None)
    ap.add_argument("--preconditioners", default="jacobi,amg,ssor")
    ap.add_argument("--preconditioner", default="jacobi", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one is not None:
        print(json.dumps(one(a.one, a.steps, a.preconditioner)))
        return
    rows = []
    for size in a.sizes.split(","):
        for pc in a.preconditioners.split(","):
            r = run_each(__file__, [size], a.steps, "requested", ["--preconditioner", pc])[0]
            rows.append(r | {"preconditioner": pc})
    res = HERE / "results"
    res.mkdir(exist_ok=True)
    (res / "fluid_step.json").write_text(json.dumps(rows, indent=1))
    lines = ["| fluid | walls | pressure preconditioner | s/step | stencils | surface | assembly | pressure solve | update | BiCGStab(2) products | peak RSS |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['requested']:.0f} | failed | {r['preconditioner']} | | | | | | | | |")
            continue
        lines.append(f"| {r['fluid']} | {r['walls']} | {r['preconditioner']} | {r['s_per_step']:.3f} | {r['stencils_s']:.3f} | {r['surface_s']:.3f} | "
                     f"{r['assembly_s']:.3f} | {r['pressure_solve_s']:.3f} | {r['update_s']:.3f} | {r['pressure_iterations']:.0f} | "
                     f"{r['peak_rss_MiB']:.0f} MiB |")
    (res / "fluid_step.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
