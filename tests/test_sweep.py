"""`ferrox sweep`: a study's cases run on a local Dask cluster; a worker that dies mid-case
costs nothing but time: the case reruns on another worker from its last checkpoint and ends
bit for bit as an uninterrupted run."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dask.distributed")

from ferrox.config import load_case  # noqa: E402
from ferrox.fluidcase import run_fluid_case  # noqa: E402
from ferrox.sweep import expand, load_study, run_sweep  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["set.run.t_end=0.0016", "set.run.output_every=0.0004", "set.run.checkpoint_every=2",
         "set.geometry.container_radius=0.006", "grid.geometry.depth=[0.0025, 0.003]", "grid.magnetics.magnet_gap=[0.004]"]


def _series(path):
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def test_study_validates_every_case_before_work(tmp_path):
    study = load_study(ROOT / "cases" / "ferrofluid_study.toml")
    cases = expand(study)
    assert len(cases) == 12
    names = {n for n, _, _ in cases}
    assert "depth=0.0045_magnet_gap=0.007" in names
    from ferrox.config import CaseError
    with pytest.raises(CaseError, match="viscosity"):
        expand(load_study(ROOT / "cases" / "ferrofluid_study.toml", ["set.fluid.viscosity=-1"]))
    with pytest.raises(CaseError, match="depth"):
        # 4.2 mm is not a whole number of 0.5 mm particle layers
        expand(load_study(ROOT / "cases" / "ferrofluid_study.toml", ["grid.geometry.depth=[0.0042]"]))
    with pytest.raises(CaseError, match="observable"):
        expand(load_study(ROOT / "cases" / "ferrofluid_study.toml", ["observable='front_x_m'"]))
    with pytest.raises(CaseError, match="same name"):
        expand(load_study(ROOT / "cases" / "ferrofluid_study.toml", ["grid.geometry.depth=[0.005, 0.005]"]))
    with pytest.raises(CaseError, match="title"):
        load_study(ROOT / "cases" / "ferrofluid_study.toml", ["title.x=1"])


def test_sweep_survives_a_worker_dying(tmp_path):
    study = load_study(ROOT / "cases" / "ferrofluid_study.toml", SMALL)
    victim = "depth=0.0025_magnet_gap=0.004"
    s = run_sweep(study, tmp_path / "study", workers=2, echo=lambda m: None, die_once=(victim, 3))
    assert (tmp_path / "study" / f".{victim}.died").exists()  # the first attempt did kill its worker
    assert set(s["status"].values()) == {"complete"}, s["status"]
    assert s["results"][victim]["resumed"] is True
    table = (tmp_path / "study" / "table.csv").read_text().splitlines()
    assert len(table) == 3 and "max_center_height_m" in table[0]
    assert (tmp_path / "study" / "all_cases.png").stat().st_size > 0
    assert "findings" in json.loads((tmp_path / "study" / "summary.json").read_text())
    # the interrupted case equals the same case run without interruption, bit for bit
    name, _, data = next(c for c in expand(study) if c[0] == victim)
    run_fluid_case(load_case(data), tmp_path / "straight", echo=lambda m: None, progress=False)
    a = _series(tmp_path / "study" / "cases" / victim / "series.csv")
    b = _series(tmp_path / "straight" / "series.csv")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_changed_study_does_not_reuse_old_case_folders(tmp_path):
    small = [a for a in SMALL if not a.startswith("grid.geometry.depth")] + ["grid.geometry.depth=[0.0025]",
                                                                            "set.run.t_end=0.0004"]
    first = run_sweep(load_study(ROOT / "cases" / "ferrofluid_study.toml", small), tmp_path / "s", workers=1,
                      echo=lambda m: None)
    assert set(first["status"].values()) == {"complete"}
    again = run_sweep(load_study(ROOT / "cases" / "ferrofluid_study.toml", small), tmp_path / "s", workers=1,
                      echo=lambda m: None)
    assert all(r.get("reused") for r in again["results"].values())  # the same study: nothing rerun
    changed = run_sweep(load_study(ROOT / "cases" / "ferrofluid_study.toml", small + ["set.fluid.viscosity=0.05"]),
                        tmp_path / "s", workers=1, echo=lambda m: None)
    (r,) = changed["results"].values()
    assert r["status"] == "failed" and "different case" in r["error"]
