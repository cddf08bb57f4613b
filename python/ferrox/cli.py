"""The ``ferrox`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__


def _cmd_field(args) -> int:
    from .config import CaseError, load_case
    from .fieldcase import run_field_case

    from .config import FieldCase
    try:
        case = load_case(args.case, args.set, model=FieldCase)
    except CaseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = _out_dir(args, Path("runs") / Path(args.case).stem)
    if out is None:
        return 2
    return _guarded(lambda: _print_files(run_field_case(case, out)))


def _cmd_run(args) -> int:
    from .cases import BUILTIN
    from .config import CaseError, load_case

    source = args.case
    try:
        if source in BUILTIN and not Path(source).exists():
            case = BUILTIN[source]()
            if args.set:
                case = load_case(case.model_dump(exclude_none=True), args.set)
        else:
            case = load_case(source, args.set)
    except CaseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = _out_dir(args, Path("runs") / Path(source).stem)
    if out is None:
        return 2

    def go():
        if case.kind == "powder":
            from .powdercase import run_powder_case
            run_powder_case(case, out)
        elif case.kind == "fluid":
            from .fluidcase import run_fluid_case
            run_fluid_case(case, out)
        else:
            from .fieldcase import run_field_case
            _print_files(run_field_case(case, out))
    return _guarded(go)


def _cmd_resume(args) -> int:
    from .config import CaseError, load_case

    run = Path(args.run_dir)
    try:
        case = load_case(run / "case.resolved.toml")
    except CaseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if case.kind == "fluid":
        from .fluidcase import run_fluid_case
        return _guarded(lambda: run_fluid_case(case, run, resume=True))
    if case.kind != "powder":
        print(f"error: {run} is a '{case.kind}' run; only powder and fluid runs have checkpoints", file=sys.stderr)
        return 2
    from .powdercase import run_powder_case
    return _guarded(lambda: run_powder_case(case, run, resume=True))


def _cmd_sweep(args) -> int:
    from .config import CaseError
    from .sweep import load_study, run_sweep
    try:
        study = load_study(args.study, args.set)
        from .sweep import expand
        expand(study)  # every case validated before any work
    except CaseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"error: invalid --workers = {args.workers}: at least 1", file=sys.stderr)
        return 2
    out = _out_dir(args, Path("runs") / Path(args.study).stem)
    if out is None:
        return 2
    result = {}
    rc = _guarded(lambda: result.update(run_sweep(study, out, scheduler=args.scheduler, workers=args.workers)))
    bad = [n for n, st in result.get("status", {}).items() if st != "complete"]
    if rc == 0 and bad:
        print(f"error: {len(bad)} of {len(result['status'])} cases did not complete: {', '.join(bad)}", file=sys.stderr)
        return 3
    return rc


def _out_dir(args, default: Path) -> Path | None:
    """The run folder of ``--out`` (or ``default``); None, with the message printed, when it
    names something that is not a folder."""
    out = Path(args.out) if getattr(args, "out", None) else default
    if out.exists() and not out.is_dir():
        print(f"error: invalid --out = {str(out)!r}: it exists and is not a folder", file=sys.stderr)
        return None
    return out


def _guarded(fn) -> int:
    """Runs ``fn``; bad input exits 2, a run that stopped (unstable, not converged) exits 3,
    each with its message. A folder or file that cannot be written (a run folder's path
    through a file, no permission) is bad input too."""
    from . import SolverError
    try:
        fn()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: {e.strerror or e} ({e.filename or ''})", file=sys.stderr)
        return 2
    except SolverError as e:
        print(f"error: the run stopped: {e}", file=sys.stderr)
        return 3
    return 0


def _print_files(run):
    print(f"run folder: {run.out.resolve()}")
    for f in run.files:
        print(f"  {f}")


def _cmd_demo(args) -> int:
    out = _out_dir(args, Path(args.out))
    if out is None:
        return 2
    if args.which == "thesis_check":
        return _guarded(lambda: _demo_thesis_check(out))
    from .cases import ferrofluid_dome_coarse
    from .fluidcase import run_fluid_case

    case = ferrofluid_dome_coarse()
    if args.set:
        from .config import CaseError, load_case
        try:
            case = load_case(case.model_dump(exclude_none=True), args.set)
        except CaseError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    print("ferrox demo: a ferrofluid layer rises into a dome over a magnet (thesis Sec. 3.2, 1 mm spacing)")

    def go():
        summary = run_fluid_case(case, out)
        print(f"run folder: {out.resolve()}")
        for f in sorted(p.name for p in out.iterdir() if p.suffix in (".csv", ".png", ".json", ".pvd")):
            print(f"  {f}")
        return summary
    return _guarded(go)


def _demo_thesis_check(out: Path) -> None:
    import numpy as np

    from .cases import thesis_check
    from .fieldcase import run_field_case
    from .io import write_csv
    from .plot import line_plot
    from .validation.fem2d import thesis_check_fem

    case = thesis_check()
    print("ferrox demo: thesis Sec. 2.2.3 check case (magnet + mu_r 3000 iron, 150 cells, depth 1 m)")
    run = run_field_case(case, out)
    # Fig. 2.8: H_y along A-B, with an independent 2-D finite-element solution for reference
    ln = case.lines[0]
    y = np.linspace(ln.start[1], ln.end[1], ln.points)
    x = np.full_like(y, ln.start[0])
    pts = np.column_stack([x, y, np.zeros_like(y)])
    hy = run.solution.H(pts)[:, 1]
    print("computing the 2-D FEM reference (scikit-fem, A_z formulation) ...")
    fem = thesis_check_fem(y, x=ln.start[0])
    run.files.append(write_csv(out / "fig2_8_Hy.csv", {"y_m": y, "Hy_mom_A_per_m": hy, "Hy_fem2d_A_per_m": fem}))
    run.files.append(line_plot(out / "fig2_8_Hy.png", y * 1e3, {"MoM (ferrox, 150 cells)": hy}, "H_y [A/m]",
                               "H_y along A-B (thesis Fig. 2.8)", reference={"2-D FEM (scikit-fem)": (y * 1e3, fem)},
                               xlabel="y [mm]"))
    _print_files(run)


def _cmd_cases(args) -> int:
    from .cases import BUILTIN

    for name, fn in BUILTIN.items():
        print(f"{name}: {fn.__doc__.strip().splitlines()[0]}")
    return 0


def _case_command(sub, name, help_text, case_help, example, fn):
    c = sub.add_parser(name, help=help_text)
    c.add_argument("case", help=case_help)
    c.add_argument("--out", help="run folder (default runs/<case name>)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help=f"override a case value by dotted key, e.g. {example}")
    c.set_defaults(fn=fn)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="ferrox", description="Mesh-free magnetic fluid and powder simulation.")
    p.add_argument("--version", action="version", version=f"ferrox {__version__}")
    sub = p.add_subparsers(dest="cmd", required=True)
    _case_command(sub, "field", "solve a magnetostatic case file; write CSV, VTK and PNG", "case file (TOML)",
                  "blocks.0.chi=999", _cmd_field)
    _case_command(sub, "run", "run a case file (field, powder or fluid) or a built-in case into a run folder",
                  "case file (TOML) or built-in case name (see `ferrox cases`)", "run.steps=2000", _cmd_run)
    rs = sub.add_parser("resume", help="continue an interrupted powder or fluid run from its checkpoint")
    rs.add_argument("run_dir", help="the run folder (holds case.resolved.toml and checkpoint.npz)")
    rs.set_defaults(fn=_cmd_resume)
    sw = sub.add_parser("sweep", help="run a parameter study (a sweep file or a built-in study) on Dask")
    sw.add_argument("study", help="study file (TOML, kind = 'sweep') or built-in study name, e.g. ferrofluid_study")
    sw.add_argument("--out", help="study folder (default runs/<study name>)")
    sw.add_argument("--scheduler", help="address of a Dask scheduler (default: a local cluster)")
    sw.add_argument("--workers", type=int, help="local cluster: worker processes (default: one per two cores)")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a study value, e.g. 'set.run.t_end=0.01' or 'grid.magnetics.magnet_gap=[0.007]'")
    sw.set_defaults(fn=_cmd_sweep)
    d = sub.add_parser("demo", help="run the built-in demo case (the ferrofluid dome, thesis Sec. 3.2, coarse)")
    d.add_argument("--out", default="runs/demo")
    d.add_argument("--which", choices=["dome", "thesis_check"], default="dome",
                   help="dome (default): the ferrofluid dome; thesis_check: the Sec. 2.2.3 field case vs 2-D FEM")
    d.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a case value, e.g. run.t_end=0.02")
    d.set_defaults(fn=_cmd_demo)
    c = sub.add_parser("cases", help="list the built-in cases")
    c.set_defaults(fn=_cmd_cases)
    args = p.parse_args(argv)
    from .interrupt import RunInterrupted
    try:
        return args.fn(args)
    except RunInterrupted as e:
        # SIGINT / SIGTERM during a run: it stopped at a step boundary with a checkpoint there
        print(f"interrupted: {e}; continue with `ferrox resume {Path(e.checkpoint).parent}`", file=sys.stderr)
        return 128 + e.signum
    except KeyboardInterrupt:
        # outputs and checkpoints are written whole (to a temporary file, then renamed), so an
        # interrupted run's folder holds its last checkpoint and complete files only
        where = getattr(args, "run_dir", None) or getattr(args, "out", None)
        how = f"; continue a fluid or powder run with `ferrox resume {where or '<run folder>'}`" if args.cmd in ("run", "resume", "demo") else ""
        print(f"interrupted: the run folder keeps its last checkpoint (if one was written) and the outputs written before it{how}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
