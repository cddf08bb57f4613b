"""One benchmark case in one implementation, in a fresh process; prints a JSON line.

    python runner.py --impl ferrox|magpylib|mmr --case NAME --repeats N

Run by run_all.py: ferrox in the project's environment, the peers in their own
(benchmarks/.envs/peers). Each case builds the same problem from the same seed.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np

CASES = {}


def case(name):
    def deco(fn):
        CASES[name] = fn
        return fn
    return deco


def _points(n=1_000_000, seed=7):
    return (np.random.default_rng(seed).random((n, 3)) - 0.5) * 0.05


def _field(impl, J):
    pts = _points()
    if impl == "ferrox":
        import ferrox as fx
        sol = fx.MagneticSystem(sources=[fx.CuboidMagnet(center=(0, 0, 0), size=(0.01,) * 3, polarization=J)]).unsolved()
        run = lambda: sol.B(pts)  # noqa: E731
    elif impl == "magpylib":
        import magpylib as magpy
        src = magpy.magnet.Cuboid(polarization=J, dimension=(0.01,) * 3)
        run = lambda: src.getB(pts)  # noqa: E731
    else:
        raise SystemExit(f"no {impl} for this case")
    return run, lambda B: {"B_first_T": B[:3].tolist(), "sum_abs_B_T": float(np.abs(B).sum())}


@case("field_1e6_Jz")
def field_z(impl):
    return _field(impl, (0.0, 0.0, 1.0))


@case("field_1e6_Jxyz")
def field_xyz(impl):
    return _field(impl, (0.3, 0.2, 1.0))


GAP = np.array([[0.0, 0.0, 0.0075], [0.008, 0.0, 0.015]])


def _soft_iron(impl, n, solver=None):
    if impl == "ferrox":
        import ferrox as fx

        def run():
            magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01,) * 3, polarization=(0, 0, 1.0))
            iron = fx.SoftBlock(center=(0, 0, 0.015), size=(0.01,) * 3, chi=999.0, cells=(n, n, n))
            system = fx.MagneticSystem(sources=[magnet], bodies=[iron])
            if solver == "fft-gmres":  # the FFT operator with restarted GMRES instead of CG
                sol = system.solve("fft", tolerance=1e-8, krylov="gmres")
            else:
                sol = system.solve(solver or "auto", tolerance=1e-8)
            return sol, iron

        def answer(res):
            sol, iron = res
            return {"B_gap_T": sol.B(GAP).tolist(), "mean_Jz_T": float(sol.polarization(iron)[:, 2].mean()),
                    "Fz_N": float(sol.force(iron)[2]), "method": sol.report["method"],
                    "krylov": sol.report.get("krylov"), "iterations": sol.report["iterations"]}
        return run, answer
    if impl == "mmr":
        import magpylib as magpy
        from magpylib_material_response.demag import apply_demag
        from magpylib_material_response.meshing import mesh_Cuboid

        def run():
            magnet = magpy.magnet.Cuboid(polarization=(0, 0, 1.0), dimension=(0.01,) * 3)
            magnet.susceptibility = 0.0
            iron = magpy.magnet.Cuboid(polarization=(0, 0, 0), dimension=(0.01,) * 3, position=(0, 0, 0.015))
            mesh = mesh_Cuboid(iron, (n, n, n))
            mesh.susceptibility = 999.0
            coll = magpy.Collection(magnet, mesh)
            kw = {} if solver == "direct" else {"solver_tol": 1e-8}
            apply_demag(coll, inplace=True, solver=solver or "auto", **kw)
            return magnet, mesh

        def answer(res):
            magnet, mesh = res
            J = np.array([c.orientation.apply(c.polarization) for c in mesh.sources_all])
            F, _ = magpy.getFT(magnet, mesh, meshing=1, eps=1e-7)
            return {"B_gap_T": magpy.getB([magnet, mesh], GAP, sumup=True).tolist(), "mean_Jz_T": float(J[:, 2].mean()),
                    "Fz_N": float(F[2]), "method": solver or "auto"}
        return run, answer
    raise SystemExit(f"no {impl} for this case")


for _n in (10, 20, 30, 40):
    CASES[f"soft_iron_{_n}"] = (lambda n: lambda impl: _soft_iron(impl, n))(_n)
CASES["soft_iron_10_direct"] = lambda impl: _soft_iron(impl, 10, "direct" if impl == "mmr" else "dense-lu")


def _grouped_iron(n):
    """The soft-iron cube as n^3 particles (an ElementSet) solved with 2x2x2 grouping."""
    import ferrox as fx

    h = 0.01 / n
    ax = (np.arange(n) + 0.5) * h - 0.005
    X, Y, Z = np.meshgrid(ax, ax, ax + 0.015, indexing="ij")
    centers = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])

    def run():
        magnet = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01,) * 3, polarization=(0, 0, 1.0))
        iron = fx.ElementSet(centers, h, 999.0)
        sol = fx.MagneticSystem(sources=[magnet], bodies=[iron]).solve("grouped", voxel=2 * h, tolerance=1e-8)
        return sol, iron

    def answer(res):
        sol, iron = res
        return {"B_gap_T": sol.B(GAP).tolist(), "mean_Jz_T": float(sol.polarization(iron)[:, 2].mean()),
                "Fz_N": float(sol.force(iron)[2]), "method": sol.report["method"], "iterations": sol.report["iterations"]}
    return run, answer


def scaling_case(impl: str, n: int, solver: str):
    if solver == "grouped":
        return _grouped_iron(n)
    return _soft_iron(impl, n, None if solver == "auto" else solver)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--impl", required=True)
    ap.add_argument("--case", required=True, choices=sorted(CASES) + ["scaling"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--n", type=int, default=10, help="scaling: cells per edge")
    ap.add_argument("--solver", default="auto", help="scaling: fft, fft-gmres, potential, dense-gmres, grouped, auto")
    a = ap.parse_args()
    if a.case == "scaling":
        run, answer = scaling_case(a.impl, a.n, a.solver)
    else:
        run, answer = CASES[a.case](a.impl)
    times = []
    res = None
    for _ in range(a.repeats):
        t = time.perf_counter()
        res = run()
        times.append(time.perf_counter() - t)
    out = {"impl": a.impl, "case": a.case, "n": a.n, "solver": a.solver, "times_s": times, "median_s": float(np.median(times)),
           "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "answer": answer(res)}
    print(json.dumps(out))


if __name__ == "__main__":
    sys.exit(main())
