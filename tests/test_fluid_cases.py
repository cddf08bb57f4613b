"""Fluid cases through the CLI: small versions of the shipped case files, resume bit for bit,
bad input refused before work starts."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ferrox.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_case_files_equal_the_builtins():
    # (the fluid and ferrofluid cases; tests/test_powder_cases.py checks the powders'. Until
    # 2026-12-20 the built-in ferrofluid_dome still had the pressure tolerance 1e-8 that the
    # shipped file had changed to 1e-10)
    for name in ("dam_break", "hydrostatic_tank", "droplet", "ferrofluid_dome", "ferrofluid_dome_coarse",
                 "ferrofluid_study_base", "ferrofluid_study"):
        assert (ROOT / "cases" / f"{name}.toml").read_text() == \
            (ROOT / "python" / "ferrox" / "cases" / "files" / f"{name}.toml").read_text()


def test_dam_break_case_runs_and_writes_its_outputs(tmp_path):
    out = tmp_path / "db"
    rc = main(["run", str(ROOT / "cases" / "dam_break.toml"), "--out", str(out), "--set", "run.t_end=0.03",
               "--set", "run.output_every=0.01"])
    assert rc == 0
    for f in ("case.resolved.toml", "series.csv", "fluid.pvd", "front.png", "summary.json", "log.txt", "fluid_00003.vtu"):
        assert (out / f).exists(), f
    assert not (out / "checkpoint.npz").exists()
    s = np.genfromtxt(out / "series.csv", delimiter=",", names=True)
    assert {"time_s", "front_x_m"} <= set(s.dtype.names)
    assert s["front_x_m"][0] == pytest.approx(0.05715)
    assert np.all(np.diff(s["front_x_m"]) >= 0)  # the surge front advances
    assert "column_width = 0.05715" in (out / "case.resolved.toml").read_text()


def test_tank_case_is_hydrostatic(tmp_path):
    out = tmp_path / "tank"
    # the pressure solved to 1e-12 (the case's 1e-8 bounds the error only to ~1e-5 Pa here,
    # where a solve may stop), so that what is checked is the discretization's exactness
    rc = main(["run", "hydrostatic_tank", "--out", str(out), "--set", "run.t_end=0.1", "--set", "geometry.depth=0.12",
               "--set", "geometry.tank_length=0.06", "--set", "geometry.channel_width=0.06",
               "--set", "run.pressure_tolerance=1e-12"])
    assert rc == 0
    s = np.genfromtxt(out / "series.csv", delimiter=",", names=True)
    # exact on a lattice (walls end at the fluid level): round-off of rho g H = 1177 Pa
    assert s["max_pressure_error_Pa"].max() < 1e-6
    assert s["max_speed_m_per_s"].max() < 1e-9


def _assert_same_outputs(full, part):
    """The two run folders' series and last VTK file are the same bit for bit."""
    assert (full / "series.csv").read_text() == (part / "series.csv").read_text()
    import meshio
    a = meshio.read(full / "fluid_00004.vtu")
    b = meshio.read(part / "fluid_00004.vtu")
    assert np.array_equal(a.points, b.points)
    assert np.array_equal(a.point_data["pressure_Pa"], b.point_data["pressure_Pa"])


def test_resume_continues_bit_for_bit(tmp_path):
    args = ["--set", "run.t_end=0.02", "--set", "run.output_every=0.005", "--set", "run.checkpoint_every=10"]
    full, part = tmp_path / "full", tmp_path / "part"
    assert main(["run", "dam_break", "--out", str(full), *args]) == 0
    from ferrox.config import load_case
    from ferrox.fluidcase import run_fluid_case
    case = load_case(ROOT / "cases" / "dam_break.toml", [a for a in args if a != "--set"])
    r = run_fluid_case(case, part, echo=lambda m: None, stop_after=15)
    assert r["status"] == "interrupted" and (part / "checkpoint.npz").exists()
    assert main(["resume", str(part)]) == 0
    _assert_same_outputs(full, part)


def test_a_signal_stops_the_run_at_a_step_with_its_checkpoint_and_resume_continues_bit_for_bit(tmp_path, signal_at_first_line):
    # SIGTERM (or Ctrl-C) during a run: it stops at its next step boundary with a checkpoint
    # written there (no steps lost), says so in its log, and `ferrox resume` then gives the
    # uninterrupted run's outputs bit for bit. The signal is sent by the run's first log line,
    # so it arrives before the first step (a deterministic place to stop: after step 1).
    import signal
    from ferrox.config import load_case
    from ferrox.fluidcase import run_fluid_case
    from ferrox.interrupt import RunInterrupted
    args = ["run.t_end=0.02", "run.output_every=0.005", "run.checkpoint_every=1000"]
    full, part = tmp_path / "full", tmp_path / "part"
    case = load_case(ROOT / "cases" / "dam_break.toml", args)
    run_fluid_case(case, full, echo=lambda m: None)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(RunInterrupted) as e:
        run_fluid_case(case, part, echo=signal_at_first_line(signal.SIGTERM))
    assert e.value.signum == signal.SIGTERM and e.value.step == 1
    assert signal.getsignal(signal.SIGTERM) is before  # the run's handlers are gone
    from ferrox.io.checkpoint import load_meta
    assert load_meta(part / "checkpoint.npz", ("rows",))["k_out"] == 0
    assert "stopped on SIGTERM at step 1" in (part / "log.txt").read_text()
    assert main(["resume", str(part)]) == 0
    _assert_same_outputs(full, part)


def test_a_damaged_checkpoint_is_refused_by_name(tmp_path, capsys):
    from ferrox.config import load_case
    from ferrox.fluidcase import run_fluid_case
    case = load_case(ROOT / "cases" / "dam_break.toml", ["run.t_end=0.02", "run.output_every=0.005",
                                                         "run.checkpoint_every=5"])
    run_fluid_case(case, tmp_path, echo=lambda m: None, stop_after=5)
    ck = tmp_path / "checkpoint.npz"
    data = ck.read_bytes()
    for damaged in (data[: len(data) // 2], b"", b"not a checkpoint"):
        ck.write_bytes(damaged)
        assert main(["resume", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert "invalid checkpoint" in err and str(ck) in err and "Traceback" not in err, err


def test_fixed_step_longer_than_the_run_is_refused(tmp_path, capsys):
    assert main(["run", "dam_break", "--out", str(tmp_path / "bad"), "--set", "run.t_end=0.004",
                 "--set", "run.dt=0.5"]) == 2
    assert "longer than t_end" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    assert main(["run", "dam_break", "--out", str(tmp_path / "bad"), "--set", "run.dt=true"]) == 2
    assert "run.dt" in capsys.readouterr().err


def test_progress_lines_do_not_change_the_run(tmp_path, monkeypatch):
    # progress lines come every PROGRESS_SECONDS of wall time, the steps run in chunks sized
    # to that; with a tiny interval (a chunk of one step, a line after each) the run is the
    # one without progress, bit for bit
    import ferrox.fluidcase as fc
    from ferrox.config import load_case
    case = load_case(ROOT / "cases" / "dam_break.toml", ["run.t_end=0.01", "run.output_every=0.005"])
    quiet = fc.run_fluid_case(case, tmp_path / "quiet", echo=lambda m: None, progress=False)
    monkeypatch.setattr(fc, "PROGRESS_SECONDS", 1e-9)
    said = []
    chatty = fc.run_fluid_case(case, tmp_path / "chatty", echo=said.append, progress=True)
    assert quiet["status"] == chatty["status"] == "complete" and quiet["steps"] == chatty["steps"]
    assert sum("ETA" in m for m in said) >= quiet["steps"] - 2  # a line after (nearly) every step
    assert (tmp_path / "quiet" / "series.csv").read_text() == (tmp_path / "chatty" / "series.csv").read_text()


@pytest.mark.parametrize("override, field", [
    ("geometry.column_width=null", "column_width"),
    ("geometry.radius=0.01", "geometry.radius is not used by scenario 'dam_break'"),
    ("fluid.spacing=-1", "spacing"),
    ("run.cfl=3", "cfl"),
    ("scenario=waterfall", "scenario"),
])
def test_bad_case_input_names_the_field(tmp_path, capsys, override, field):
    rc = main(["run", "dam_break", "--out", str(tmp_path / "bad"), "--set", override])
    assert rc == 2
    assert field in capsys.readouterr().err
    assert not (tmp_path / "bad" / "series.csv").exists()


def test_unstable_run_stops_cleanly_and_keeps_the_last_good_state(tmp_path, capsys):
    out = tmp_path / "burst"
    rc = main(["run", "droplet", "--out", str(out), "--set", "geometry.oscillation_rate=10000", "--set", "run.dt=1e-3",
               "--set", "run.t_end=0.01", "--set", "run.output_every=0.001"])
    assert rc == 3
    err = capsys.readouterr().err
    assert "the run stopped" in err and "left the bounds" in err
    assert (out / "checkpoint.npz").exists() and (out / "series.csv").exists()
    assert json.loads((out / "summary.json").read_text())["status"] == "stopped"
