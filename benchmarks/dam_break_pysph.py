"""The 3-D dam break side by side with PySPH (issue 5): the same geometry, the same particles,
the same physical time; wall time and the surge-front error against Martin & Moyce (1952) of
each, in one run.

Builds PySPH 1.0b2 from PyPI into its own environment (benchmarks/.envs/pysph; about 6 min the
first time: numpy 2.2 + Cython 3.0.12 as the 1.0b2 sdist was released with; its pyproject asks
for numpy >= 2), then for each resolution runs ferrox (WLSM, this package) and PySPH (WCSPH,
benchmarks/pysph_dam_break_app.py), each in a fresh process, ``--repeats`` times with 1 and
2 threads. The front is measured the same way for both (ferrox.validation.fluid.surge_front:
the foremost particle of the largest connected cluster, plus half a spacing) at every
T = t sqrt(2 g / a) multiple of 0.1, and compared with Martin & Moyce's points up to ``--t-end``.
PySPH's compile step (first run of a configuration, cached in its HOME) is done by a warm-up
run and not timed.

    python benchmarks/dam_break_pysph.py [--sizes 10,20] [--width 0.4] [--repeats 3] [--threads 1,2] [--out NAME]
                                         [--preconditioner ssor|ssor:B|jacobi|amg|amg:K] [--models 0:none,0.12:floor]

``--models``: ferrox's turbulence models, each its own ferrox run (and table row) in every
repeat against the same PySPH run: C_s:WALL, C_s the sub-particle-scale Smagorinsky constant
(0: water's viscosity alone), WALL ``none`` (no-slip walls) or ``floor`` (the smooth-wall log
law on the floor).

Writes benchmarks/results/NAME.{json,md} (default dam_break_pysph). docs/benchmarks.md used
`--sizes 10 --repeats 3` and `--sizes 20 --repeats 1 --threads 2 --out dam_break_pysph_20`
(one a / h = 20 run takes 4-8 minutes).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import venv
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ENV = HERE / ".envs" / "pysph"
PYSPH_HOME = HERE / ".envs" / "pysph-home"  # PySPH's compiled-code cache (~/.pysph)
BUILD = ["numpy==2.2.6", "Cython==3.0.12", "setuptools==80.9.0", "wheel==0.45.1", "Mako==1.3.10",
         "MarkupSafe==3.0.4", "pytools==2025.1.6", "platformdirs==4.14.10", "siphash24==1.9",
         "typing_extensions==4.16.0", "Beaker==1.13.0"]
A = 0.05715
G = 9.81


def pysph_python() -> str:
    py = ENV / "bin" / "python"
    if py.exists():
        r = subprocess.run([str(py), "-c", "import pysph.base.nnps_base"], capture_output=True)
        if r.returncode == 0:
            return str(py)
    venv.create(ENV, with_pip=True, clear=True)
    pip = [str(py), "-m", "pip", "install", "-q", "--no-cache-dir"]
    subprocess.run([*pip, "pip==25.1.1"], check=True)
    subprocess.run([*pip, *BUILD], check=True)
    subprocess.run([*pip, "--no-build-isolation", "--no-deps", "cyarray==1.2", "compyle==0.9.1"], check=True)
    subprocess.run([*pip, "--no-build-isolation", "--no-deps", "pysph==1.0b2"], check=True)
    return str(py)


FERROX_RUN = r"""
import json, math, sys, time
import numpy as np
import ferrox as fx
from ferrox.validation.fluid import dam_break_setup
n_per_a, width, t_end, out, pre = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), sys.argv[4], sys.argv[5]
cs, law = float(sys.argv[6]), sys.argv[7]
a, g = 0.05715, 9.81
fluid, walls, h = dam_break_setup(a, n_per_a, width)
sim = fx.FluidSimulation(fluid, walls, spacing=h, density=1000.0, viscosity=1e-3, dt="adaptive", cfl=0.2, dt_max=1e-3,
                         pressure_preconditioner=pre, smagorinsky=cs,
                         wall_law=walls.wall_law(law))
scale = math.sqrt(2 * g / a)
snaps, Ts, failure = {"x0": np.array(sim.positions)}, [0.0], None
t0 = time.perf_counter()
k = 0
while Ts[-1] < t_end - 1e-9:
    k += 1
    try:
        sim.run(until=min(t_end, 0.1 * k) / scale)
    except fx.SolverError as e:
        failure = str(e)
        break
    Ts.append(sim.time * scale)
    snaps[f"x{k}"] = np.array(sim.positions)
wall = time.perf_counter() - t0
np.savez(out, T=np.array(Ts), dx=h, **snaps)
print(json.dumps({"seconds": wall, "steps": sim.step, "fluid": len(fluid), "walls": len(walls), "failure": failure}))
"""


def fronts(npz: str) -> tuple[np.ndarray, np.ndarray]:
    from ferrox.validation.fluid import surge_front
    d = np.load(npz)
    T = d["T"]
    Z = np.array([surge_front(d[f"x{i}"], float(d["dx"])) / A for i in range(len(T))])
    return T, Z


def errors(T, Z, t_end):
    from ferrox.validation.fluid import MARTIN_MOYCE_T, MARTIN_MOYCE_Z
    sel = (MARTIN_MOYCE_T <= min(T.max(), t_end) + 1e-9) & (MARTIN_MOYCE_Z < 3.9)
    ours = np.interp(MARTIN_MOYCE_T[sel], T, Z)
    return MARTIN_MOYCE_T[sel].tolist(), (ours / MARTIN_MOYCE_Z[sel] - 1).tolist()


def run_ferrox(n, width, t_end, threads, tmp, preconditioner="ssor", model="0:none"):
    smagorinsky, law = model.split(":")
    out = os.path.join(tmp, f"ferrox_{n}_{threads}_{preconditioner.replace(':', '')}_{smagorinsky}_{law}.npz")
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", FERROX_RUN, str(n), str(width), str(t_end), out, preconditioner, smagorinsky, law],
                       capture_output=True, text=True, env=env)
    total = time.perf_counter() - t
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    info = json.loads(r.stdout.strip().splitlines()[-1])
    info["process_s"] = total
    return info, out


def run_pysph(py, n, width, t_end, threads, tmp, warmup=False):
    d = os.path.join(tmp, f"pysph_{n}_{threads}_{'w' if warmup else 'r'}")
    env = dict(os.environ, HOME=str(PYSPH_HOME), OMP_NUM_THREADS=str(threads), PYTHONPATH="")
    cmd = [py, str(HERE / "pysph_dam_break_app.py"), "--n-per-a", str(n), "--width", str(width), "--t-end",
           str(0.05 if warmup else t_end), "-d", d, "--disable-output"]
    if threads > 1:
        cmd.append("--openmp")
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    total = time.perf_counter() - t
    if r.returncode != 0:
        raise RuntimeError(r.stdout[-1500:] + r.stderr[-1500:])
    run_s = next((float(line.split()[2]) for line in r.stdout.splitlines() if line.startswith("Run took")), None)
    steps = next((int(line.split()[1]) for line in r.stdout.splitlines() if line.startswith("steps ")), None)
    return {"seconds": run_s, "process_s": total, "steps": steps}, os.path.join(d, "fronts.npz")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="10,20", help="particles across the column a (a / h)")
    ap.add_argument("--width", type=float, default=0.4, help="channel width / a (0.4: 4 spacings at a / h = 10)")
    ap.add_argument("--t-end", type=float, default=2.5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--out", default="dam_break_pysph", help="results name (benchmarks/results/NAME.json/.md)")
    ap.add_argument("--preconditioner", default="ssor", help="ferrox's pressure preconditioner: ssor (the default), ssor:B, jacobi, amg or amg:K")
    ap.add_argument("--models", default="0:none,0.12:floor", help="ferrox's turbulence models, comma-separated C_s:WALL "
                    "(C_s the Smagorinsky constant, 0 = none; WALL none or floor: the log law of the wall on the floor); "
                    "each is its own ferrox row against the same PySPH runs")
    a = ap.parse_args()
    constants = a.models.split(",")
    for c in constants:
        cs, _, law = c.partition(":")
        try:
            ok = law in ("none", "floor") and 0.0 <= float(cs) <= 0.3
        except ValueError:
            ok = False
        if not ok:
            raise SystemExit(f"invalid --models entry {c!r}: C_s:WALL with 0 <= C_s <= 0.3 and WALL none or floor")
    py = pysph_python()
    PYSPH_HOME.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in [int(s) for s in a.sizes.split(",")]:
            width = max(1, round(a.width * n))
            for threads in [int(s) for s in a.threads.split(",")]:
                run_pysph(py, n, width, a.t_end, threads, tmp, warmup=True)
                res = {c: [] for c in constants} | {"pysph": []}
                files = {}
                for _ in range(a.repeats):  # alternate, so load drifts hit both alike
                    for c in constants:
                        info, f = run_ferrox(n, width, a.t_end, threads, tmp, a.preconditioner, c)
                        res[c].append(info)
                        files[c] = f
                    info, f = run_pysph(py, n, width, a.t_end, threads, tmp)
                    res["pysph"].append(info)
                    files["pysph"] = f

                def summary(key):
                    T, Z = fronts(files[key])
                    ts, rel = errors(T, Z, a.t_end)
                    return {"median_s": statistics.median(r["seconds"] for r in res[key]),
                            "times_s": [r["seconds"] for r in res[key]],
                            "steps": res[key][-1].get("steps"), "reached_T": float(T.max()),
                            "failure": res[key][-1].get("failure"),
                            "compare_T": ts, "rel_error": rel,
                            "max_abs_rel_error": float(np.abs(rel).max()) if rel else None,
                            "series_T": T.tolist(), "series_Z": Z.tolist()}
                pysph = summary("pysph")
                for c in constants:
                    row = {"n_per_a": n, "width": width, "threads": threads, "t_end": a.t_end, "preconditioner": a.preconditioner,
                           "model": c, "fluid": res[c][0]["fluid"], "walls": res[c][0]["walls"],
                           "ferrox": summary(c), "pysph": pysph}
                    row["speed_ratio_pysph_over_ferrox"] = row["pysph"]["median_s"] / row["ferrox"]["median_s"]
                    rows.append(row)
                    print(json.dumps({k: row[k] for k in ("n_per_a", "threads", "model", "speed_ratio_pysph_over_ferrox")}
                                     | {i: (row[i]["median_s"], row[i]["max_abs_rel_error"]) for i in ("ferrox", "pysph")}),
                          flush=True)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / f"{a.out}.json").write_text(json.dumps(rows, indent=1))
    lines = ["| a / h | fluid / walls | threads | ferrox C_s:wall | ferrox [s] | PySPH [s] | PySPH / ferrox | ferrox front error at T | PySPH front error at T |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        def errs(impl):
            e = r[impl]
            s = ", ".join(f"{t:.2f}: {100 * v:+.1f} %" for t, v in zip(e["compare_T"], e["rel_error"]))
            return s + (f" (stopped at T = {e['reached_T']:.2f})" if e["reached_T"] < r["t_end"] - 0.05 else "")
        lines.append(f"| {r['n_per_a']} | {r['fluid']} / {r['walls']} | {r['threads']} | {r['model']} | {r['ferrox']['median_s']:.1f} | "
                     f"{r['pysph']['median_s']:.1f} | {r['speed_ratio_pysph_over_ferrox']:.2f} | {errs('ferrox')} | {errs('pysph')} |")
    (HERE / "results" / f"{a.out}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
