"""Parameter sweeps on Dask (``ferrox sweep STUDY``): one case per point of a grid of
overrides of a base case, each run into its own folder by a Dask worker, then a table and
plots of the observables.

A study file (TOML, ``kind = "sweep"``)::

    kind = "sweep"
    title = "..."
    base = "ferrofluid_study_base.toml"   # a case file (relative to the study) or a built-in case
    observable = "center_height_m"       # the series.csv column the table and plots compare
    [set]                                # overrides applied to every case
    "run.t_end" = 0.05
    [grid]                               # every combination of these (dotted keys, as --set)
    "geometry.depth" = [0.0045, 0.005]
    "magnetics.magnet_gap" = [0.007, 0.008]

Each case runs with checkpoints in ``OUT/cases/NAME``; a task that was running on a worker
that died is run again by another worker (Dask reschedules it; ``retries`` more times on an
exception) and continues from the case's last checkpoint, so a lost worker costs at most one
checkpoint interval. A case folder that already holds a complete run is not run again
(``ferrox sweep`` on the same OUT continues a study).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from .config import CaseError, _Strict, load_case, set_dotted


class SweepStudy(_Strict):
    kind: Literal["sweep"] = "sweep"
    title: str = ""
    base: str = Field(description="base case: a case file (relative to the study file) or a built-in case name")
    observable: str = Field("center_height_m", description="series.csv column compared across cases")
    set: dict[str, Any] = Field(default_factory=dict, description="overrides applied to every case (dotted keys)")
    grid: dict[str, list[Any]] = Field(description="dotted key -> values; every combination is one case")
    retries: int = Field(2, ge=0, le=10, description="reruns of a case that raised an exception")
    base_dir: str = "."

    @field_validator("grid")
    @classmethod
    def _grid(cls, v):
        if not v:
            raise ValueError("the grid needs at least one parameter")
        for k, vals in v.items():
            if len(vals) == 0:
                raise ValueError(f"grid parameter {k!r} has no values")
        return v


def load_study(source: str | Path, overrides: list[str] | None = None) -> SweepStudy:
    from .config import _format, apply_overrides
    import tomllib
    from pydantic import ValidationError
    path = Path(source)
    if not path.exists():
        from .cases import STUDIES
        if str(source) in STUDIES:
            path = STUDIES[str(source)]
        else:
            raise CaseError(f"study file not found: {source}")
    if not Path(path).is_file():
        raise CaseError(f"invalid study file {path}: not a file")
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise CaseError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise CaseError(f"{path}: not a text (UTF-8) study file: {e}") from None
    except OSError as e:
        raise CaseError(f"{path}: cannot be read: {e.strerror or e}") from None
    apply_overrides(data, overrides)
    data.setdefault("base_dir", str(path.resolve().parent))
    # `--set grid.magnetics.magnet_gap=[...]` nests where the file has the flat key
    # "magnetics.magnet_gap": both become flat dotted keys, the override last
    for sec in ("set", "grid"):
        if isinstance(data.get(sec), dict):
            data[sec] = _flatten(data[sec])
    try:
        return SweepStudy.model_validate(data)
    except ValidationError as e:
        raise CaseError(_format(e, str(path))) from None


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _label(key: str) -> str:
    return key.split(".")[-1]


def expand(study: SweepStudy) -> list[tuple[str, dict, dict]]:
    """(name, parameters, validated case as a dict) for every grid point; every case is
    validated here, before any work starts."""
    from .cases import BUILTIN
    base_path = Path(study.base_dir) / study.base
    if base_path.exists():
        base = load_case(base_path).model_dump(exclude_none=True)
    elif study.base in BUILTIN:
        base = BUILTIN[study.base]().model_dump(exclude_none=True)
    else:
        raise CaseError(f"invalid base = {study.base!r}: no such case file next to the study, nor a built-in case")
    keys = list(study.grid)
    out = []
    for values in itertools.product(*(study.grid[k] for k in keys)):
        params = dict(zip(keys, values))
        data = json.loads(json.dumps(base))
        for k, v in {**study.set, **params}.items():
            try:
                set_dotted(data, k, v)
            except (IndexError, ValueError, TypeError, AttributeError) as e:
                raise CaseError(f"invalid grid/set key {k!r}: {e}") from None
        for k, v in params.items():
            if not isinstance(v, (int, float, str)) or isinstance(v, bool):
                raise CaseError(f"invalid grid value {k} = {v!r}: numbers or strings")
        name = "_".join(f"{_label(k)}={v:.12g}" if isinstance(v, (int, float)) else f"{_label(k)}={v}" for k, v in params.items())
        if any(ch in name for ch in "/\\ ,"):
            raise CaseError(f"invalid grid: case name {name!r} would contain '/', '\\', ' ' or ','")
        try:
            case = load_case(data)
            if getattr(case, "kind", None) == "fluid" and case.magnetics is not None:
                # the particles (cheap arrays) against the magnets, as the run would check
                from .fluidcase import build, check_magnets_clear
                check_magnets_clear(case, build(case)[0])
        except (CaseError, ValueError) as e:
            raise CaseError(f"case {name}: {e}") from None
        out.append((name, params, case.model_dump(exclude_none=True)))
    names = [n for n, _, _ in out]
    if len(set(names)) != len(names):
        raise CaseError(f"invalid grid: two cases have the same name ({[n for n in names if names.count(n) > 1][0]})")
    if study.observable not in _OBSERVABLES.get(out[0][2].get("scenario", ""), {study.observable}):
        raise CaseError(f"invalid observable = {study.observable!r}: scenario '{out[0][2].get('scenario')}' writes "
                        f"{sorted(_OBSERVABLES[out[0][2]['scenario']])}")
    return out


# series.csv columns of each fluid scenario (for checking a study's observable up front)
_COMMON = {"time_s", "kinetic_energy_J", "max_speed_m_per_s", "pressure_iterations"}
_OBSERVABLES = {"dome": _COMMON | {"center_height_m", "wall_level_change_m", "max_force_density_N_per_m3", "magnetic_iterations"},
                "dam_break": _COMMON | {"front_x_m", "T", "Z"}, "tank": _COMMON | {"max_pressure_error_Pa"},
                "droplet": _COMMON | {"deformation_m2", "interior_pressure_Pa"}}


def run_one(name: str, case_data: dict, folder: str, die_after_steps: int | None = None,
            die_marker: str | None = None) -> dict:
    """Runs (or continues, from its checkpoint) one case of a study; the Dask task.
    ``die_after_steps`` with ``die_marker`` (tests): the first attempt, finding no marker,
    creates it and kills its worker process after that many steps and a checkpoint."""
    from .config import load_case as _load
    from .fluidcase import run_fluid_case
    out = Path(folder)
    case = _load(case_data)
    resolved = out / "case.resolved.toml"
    if resolved.exists():
        # a folder of an earlier run: continue or reuse it only if it ran this very case
        import tomllib
        norm = lambda d: json.loads(json.dumps(d))  # noqa: E731 - tuples and lists alike
        if norm(tomllib.loads(resolved.read_text())) != norm(case.model_dump(exclude_none=True, exclude={"base_dir"})):
            raise ValueError(f"case folder {out} holds a run of a different case (the study changed); "
                             "give the sweep another --out")
        summary_file = out / "summary.json"
        if summary_file.exists() and json.loads(summary_file.read_text()).get("status") == "complete":
            return {"name": name, "status": "complete", "reused": True}
    resume = (out / "checkpoint.npz").exists()
    if die_after_steps is not None and die_marker is not None and not Path(die_marker).exists():
        Path(die_marker).write_text("died once\n")
        r = run_fluid_case(case, out, echo=lambda m: None, progress=False, resume=resume, stop_after=die_after_steps)
        if r.get("status") == "interrupted":
            os._exit(17)  # the worker process dies with the task unfinished
        return {"name": name, "status": r.get("status", "complete"), "resumed": resume, "pid": os.getpid()}
    t0 = time.perf_counter()
    try:
        s = run_fluid_case(case, out, echo=lambda m: None, progress=False, resume=resume)
    except Exception as e:  # noqa: BLE001 - reported in the table, the sweep goes on
        from . import SolverError
        if isinstance(e, SolverError):
            return {"name": name, "status": "stopped", "error": str(e), "seconds": time.perf_counter() - t0}
        raise
    return {"name": name, "status": s.get("status", "complete"), "seconds": time.perf_counter() - t0,
            "resumed": resume, "pid": os.getpid()}


def _series(folder: Path) -> dict[str, np.ndarray]:
    import csv
    with open(folder / "series.csv") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def run_sweep(study: SweepStudy, out: str | Path, scheduler: str | None = None, workers: int | None = None,
              echo=print, die_once: tuple[str, int] | None = None) -> dict:
    """Runs the study on Dask: a local cluster of ``workers`` processes (default: one per two
    cores), or the scheduler at ``scheduler`` (a real cluster; its workers must have ferrox
    installed and see ``out``). Returns the summary (also ``out/summary.json``)."""
    from dask.distributed import Client, LocalCluster, as_completed

    from .io import write_csv, write_text
    out = Path(out).resolve()
    cases = expand(study)
    echo(f"ferrox sweep: {study.title or study.base}: {len(cases)} cases into {out}")
    cluster = None
    if scheduler is None:
        n_cpu = os.cpu_count() or 1
        workers = workers or max(1, min(len(cases), n_cpu // 2))
        # each worker's Rust thread pool gets its share of the cores (the workers inherit the
        # variable when they start; this process's own value is put back)
        threads = str(max(1, n_cpu // workers))
        before = os.environ.get("RAYON_NUM_THREADS")
        os.environ["RAYON_NUM_THREADS"] = threads
        try:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
        finally:
            if before is None:
                os.environ.pop("RAYON_NUM_THREADS", None)
            else:
                os.environ["RAYON_NUM_THREADS"] = before
        client = Client(cluster)
        echo(f"  local Dask cluster: {workers} workers x {threads} threads")
    else:
        if workers is not None:
            echo(f"  note: --workers {workers} is ignored with --scheduler (the cluster has its own workers)")
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, ValueError, TypeError) as e:
            raise ValueError(f"invalid --scheduler = {scheduler!r}: no Dask scheduler answered there ({e})") from None
        echo(f"  Dask scheduler {scheduler}: {len(client.scheduler_info()['workers'])} workers")
    # the study folder once a cluster is there to fill it
    (out / "cases").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results = {}
    try:
        futs = {}
        for name, params, data in cases:
            kw = {}
            if die_once is not None and name == die_once[0]:
                kw = {"die_after_steps": die_once[1], "die_marker": str(out / f".{name}.died")}
            f = client.submit(run_one, name, data, str(out / "cases" / name), key=f"ferrox-case-{name}",
                              retries=study.retries, pure=False, **kw)
            futs[f] = (name, params)
        for f in as_completed(futs):
            name, params = futs[f]
            try:
                r = f.result()
            except Exception as e:  # noqa: BLE001
                r = {"name": name, "status": "failed", "error": f"{type(e).__name__}: {e}"}
            results[name] = r
            echo(f"  [{len(results)}/{len(cases)}] {name}: {r['status']}"
                 + (f" in {r['seconds']:.0f} s" if "seconds" in r else "") + (f" ({r['error']})" if "error" in r else ""))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    wall = time.perf_counter() - t0
    # the table: parameters, status and the observable's extremes
    obs = study.observable
    table: dict[str, list] = {k: [] for k in study.grid}
    table.update({"case": [], "status": [], f"max_{obs}": [], f"time_of_max_s": [], f"final_{obs}": []})
    curves = {}
    for name, params, _ in cases:
        for k in study.grid:
            table[k].append(params[k])
        table["case"].append(name)
        st = results.get(name, {}).get("status", "missing")
        table["status"].append(st)
        folder = out / "cases" / name
        if (folder / "series.csv").exists():
            s = _series(folder)
            y = s[obs]
            if not np.isfinite(y).any():
                table[f"max_{obs}"].append(math.nan)
                table["time_of_max_s"].append(math.nan)
                table[f"final_{obs}"].append(math.nan)
                continue
            k = int(np.nanargmax(y))
            table[f"max_{obs}"].append(float(y[k]))
            table["time_of_max_s"].append(float(s["time_s"][k]))
            table[f"final_{obs}"].append(float(y[-1]))
            curves[name] = (s["time_s"], y)
        else:
            table[f"max_{obs}"].append(math.nan)
            table["time_of_max_s"].append(math.nan)
            table[f"final_{obs}"].append(math.nan)
    write_csv(out / "table.csv", {k: np.array(v) if k not in ("case", "status") else v for k, v in table.items()})
    files = _sweep_plots(study, out, cases, curves, table)
    summary = {"title": study.title, "cases": len(cases), "wall_seconds": wall,
               "status": {n: results.get(n, {}).get("status", "missing") for n, _, _ in cases},
               "results": results, "files": [f.name for f in files]}
    if study.observable == "center_height_m":
        summary["findings"] = thesis_findings(study, table)
        for k, v in summary["findings"].items():
            echo(f"  finding: {k}: {v['holds']} ({v['detail']})")
    write_text(out / "summary.json", json.dumps(summary, indent=2, default=str))
    echo(f"done in {wall:.0f} s: {out}")
    return summary


def _sweep_plots(study, out, cases, curves, table):
    from .plot import _save
    import matplotlib.pyplot as plt
    files = []
    obs = study.observable
    fig, ax = plt.subplots(figsize=(8, 5))
    for name, (t, y) in curves.items():
        ax.plot(t * 1e3, y * 1e3 if obs.endswith("_m") else y, label=name, lw=1.2)
    ax.set_xlabel("t [ms]")
    ax.set_ylabel(obs.replace("_m", " [mm]") if obs.endswith("_m") else obs)
    ax.set_title(f"{study.title or 'sweep'}: {obs} of every case")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    files.append(_save(fig, out / "all_cases.png"))
    keys = list(study.grid)
    ymax = np.array(table[f"max_{obs}"], float)
    if len(keys) == 2:
        a, b = keys
        va, vb = np.array(table[a], float), np.array(table[b], float)
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
        for v in np.unique(va):
            sel = va == v
            axes[0].plot(vb[sel] * 1e3, ymax[sel] * 1e3, "o-", label=f"{_label(a)} = {v * 1e3:g} mm")
        axes[0].set_xlabel(f"{_label(b)} [mm]")
        for v in np.unique(vb):
            sel = vb == v
            axes[1].plot(va[sel] * 1e3, ymax[sel] * 1e3, "o-", label=f"{_label(b)} = {v * 1e3:g} mm")
        axes[1].set_xlabel(f"{_label(a)} [mm]")
        axes[2].plot((va + vb) * 1e3, ymax * 1e3, "o")
        axes[2].set_xlabel(f"{_label(a)} + {_label(b)} [mm]")
        for ax in axes:
            ax.set_ylabel(f"max {obs} [mm]")
            ax.grid(alpha=0.3)
            if ax is not axes[2]:
                ax.legend(fontsize=8)
        fig.suptitle(f"{study.title or 'sweep'}: maximum of {obs}")
        fig.tight_layout()
        files.append(_save(fig, out / "max_vs_parameters.png"))
    return files


def thesis_findings(study: SweepStudy, table: dict) -> dict:
    """The thesis's three findings (Sec. 3.3), checked on the maximum rise: smaller gap ->
    larger rise (each depth); same gap, shallower -> larger rise; same gap + depth -> the
    same rise (spread of the maxima among cases of equal d + h, relative to their mean)."""
    keys = list(study.grid)
    gap = next((k for k in keys if "gap" in k), None)
    depth = next((k for k in keys if "depth" in k), None)
    if gap is None or depth is None:
        return {}
    obs = f"max_{study.observable}"
    g = np.array(table[gap], float)
    d = np.array(table[depth], float)
    y = np.array(table[obs], float)
    out = {}

    def decreasing(group, along, name, label):
        ok, det, tested = True, [], False
        for v in np.unique(group):
            sel = (group == v) & np.isfinite(y)
            if sel.sum() < 2:
                continue
            tested = True
            ys = y[sel][np.argsort(along[sel])]
            ok &= bool(np.all(np.diff(ys) < 0))
            det.append(f"{label}={v * 1e3:g} mm: " + ", ".join(f"{q * 1e3:.3f}" for q in ys) + " mm")
        return {"holds": ok if tested else None, "detail": "; ".join(det) + f" ({name} increasing)" if tested
                else f"not testable: no two cases differ in {name} alone"}

    out["smaller gap -> larger rise"] = decreasing(d, g, "gap", "h")
    out["same gap, shallower -> larger rise"] = decreasing(g, d, "depth", "d")
    s = np.round((g + d) * 1e6).astype(int)
    spreads = []
    for sv in np.unique(s):
        sel = (s == sv) & np.isfinite(y)
        if sel.sum() >= 2:
            spreads.append((sv / 1e3, float((y[sel].max() - y[sel].min()) / np.mean(y[sel]))))
    # across all cases, for scale: the spread of the maxima between different d + h
    overall = float((np.nanmax(y) - np.nanmin(y)) / np.nanmean(y)) if np.isfinite(y).any() else math.nan
    worst = max((sp for _, sp in spreads), default=math.nan)
    out["same d + h -> same rise"] = {
        "holds": (worst < 0.25 * overall) if spreads else None,
        "detail": ", ".join(f"d+h={v:g} mm: spread {sp:.1%}" for v, sp in spreads)
                  + f"; spread over all cases {overall:.1%} (holds if every equal-sum spread < a quarter of that)"}
    return out
