"""Time per ferrofluid step (the dome case, thesis Sec. 3.2) and its split: fluid stencils,
free surface + curvature, pressure assembly and solve, update, magnetic solve (grouped MoM)
and force; at the coarse (1 mm) and the full (0.5 mm) resolution, the thesis's fixed step
2e-5 s. Each resolution runs in its own process (peak memory from getrusage); medians over
the steps after the first. From the per-step times: the full dome's 5000 steps and the
parameter study's 12 x 2500 steps, and how the study divides across Dask workers.

    python benchmarks/ferrofluid_step.py [--spacings 1e-3,5e-4] [--steps 4] [--grouping smooth]
                                         [--set fluid.radius_factor=2.6 --out NAME]

Writes benchmarks/results/ferrofluid_step.json and .md (ferrofluid_step_smooth.* with
``--grouping smooth``: the magnetic solve's voxels filled by trilinear weights). Each row carries
the hypervisor's steal share of the machine's CPU time over the steps (median; `machine_load`):
on a shared virtual machine a step time is worth reading only beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from each_in_process import run_each  # noqa: E402
from machine_load import CpuShares  # noqa: E402
ROOT = HERE.parent


def one(spacing: float, steps: int, grouping: str = "bin", sets: list[str] | None = None) -> dict:
    import numpy as np

    from ferrox.config import load_case
    from ferrox.fluidcase import _simulation, build
    case = load_case(ROOT / "cases" / "ferrofluid_dome.toml", [f"fluid.spacing={spacing}", "run.dt=2e-5",
                                                               f"magnetics.grouping={grouping}", *(sets or [])])
    t = time.perf_counter()
    x, w, v = build(case)
    sim = _simulation(case, x, w, v)
    setup = time.perf_counter() - t
    keys = ["stencils", "surface", "assembly", "pressure_solve", "update"]
    per, split = [], []
    last, mlast = sim.timings(), sim.magnetic_stats()
    steal = []
    for _ in range(steps):
        t = time.perf_counter()
        with CpuShares() as load:
            sim.run(steps=1)
        per.append(time.perf_counter() - t)
        steal.append(load.shares.get("steal", float("nan")))
        now, mnow = sim.timings(), sim.magnetic_stats()
        d = {k: now[k] - last[k] for k in keys}
        d["magnetic_solve"] = mnow["solve_seconds"] - mlast.get("solve_seconds", 0.0)
        d["force"] = mnow["force_seconds"] - mlast.get("force_seconds", 0.0)
        d["surface"] -= d["magnetic_solve"] + d["force"]  # the fluid's surface timer holds the body force
        d["its"] = now["pressure_iterations"] - last["pressure_iterations"]
        split.append(d)
        last, mlast = now, mnow
    med = lambda v: float(np.median(v[1:] if len(v) > 1 else v))  # noqa: E731
    ms = sim.magnetic_stats()
    return {"spacing_m": spacing, "grouping": grouping, "set": sets or [], "radius_factor": case.fluid.radius_factor, "fluid": len(x), "walls": len(w), "voxels": ms["elements"],
            "gmres_iterations": ms["iterations"], "setup_s": setup, "steps": steps, "s_per_step": med(per),
            **{f"{k}_s": med([s[k] for s in split]) for k in keys + ["magnetic_solve", "force"]},
            "pressure_iterations": med([s["its"] for s in split]),
            # the hypervisor's share of the machine's CPU time during the steps [%]
            "steal_percent": med(steal), "steal_percent_max": float(np.max(steal[1:] if len(steal) > 1 else steal)),
            "threads": os.environ.get("RAYON_NUM_THREADS", str(os.cpu_count())),
            "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--spacings", default="1e-3,5e-4")
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--one", type=float, default=None)
    ap.add_argument("--grouping", choices=["bin", "smooth"], default="bin")
    ap.add_argument("--set", action="append", default=[], help="a case override KEY=VALUE (repeatable), "
                    "e.g. fluid.radius_factor=2.6")
    ap.add_argument("--out", default=None, help="results file name (without suffix)")
    a = ap.parse_args()
    if a.one is not None:
        print(json.dumps(one(a.one, a.steps, a.grouping, a.set)))
        return
    rows = run_each(__file__, a.spacings.split(","), a.steps, "spacing_m", ["--grouping", a.grouping, *[f"--set={v}" for v in a.set]])
    res = HERE / "results"
    res.mkdir(exist_ok=True)
    name = a.out or ("ferrofluid_step" + ("" if a.grouping == "bin" else "_smooth"))
    (res / f"{name}.json").write_text(json.dumps(rows, indent=1))
    lines = ["| spacing | fluid | walls | voxels | s/step | stencils | surface | assembly | pressure solve | update | "
             "magnetic solve | force | peak RSS | steal | dome 5000 steps | study 12 x 2500 steps |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['spacing_m'] * 1e3:g} mm | failed | | | | | | | | | | | | | | |")
            continue
        dome_h = 5000 * r["s_per_step"] / 3600
        study_h = 12 * 2500 * r["s_per_step"] / 3600
        lines.append(f"| {r['spacing_m'] * 1e3:g} mm | {r['fluid']} | {r['walls']} | {r['voxels']} | {r['s_per_step']:.2f} | "
                     f"{r['stencils_s']:.2f} | {r['surface_s']:.2f} | {r['assembly_s']:.2f} | {r['pressure_solve_s']:.2f} | "
                     f"{r['update_s']:.2f} | {r['magnetic_solve_s']:.2f} | {r['force_s']:.3f} | {r['peak_rss_MiB']:.0f} MiB | "
                     f"{r.get('steal_percent', float('nan')):.0f} % | "
                     f"{dome_h:.1f} h | {study_h:.0f} h |")
    (res / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
