"""The command line: the demo and a case file run end to end into a run folder with real
outputs; bad case files are refused with the field named."""

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def ferrox(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ferrox.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_thesis_check_demo_writes_outputs(tmp_path):
    r = ferrox("demo", "--which", "thesis_check", "--out", str(tmp_path / "demo"))
    assert r.returncode == 0, r.stderr
    out = tmp_path / "demo"
    for name in ("fig2_8_Hy.png", "fig2_8_Hy.csv", "elements.vtu", "magnets.vtu", "line_A-B.csv",
                 "plane_xy.png", "case.resolved.toml", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    assert str(out.resolve()) in r.stdout
    with open(out / "fig2_8_Hy.csv") as fh:
        rows = list(csv.DictReader(fh))
    mom = np.array([float(r["Hy_mom_A_per_m"]) for r in rows])
    fem = np.array([float(r["Hy_fem2d_A_per_m"]) for r in rows])
    assert np.all(np.isfinite(mom)) and np.all(np.isfinite(fem))
    # inside the magnet H_y ~ -6.8e5 A/m (demagnetizing field of a flat magnet, J = 1 T)
    y = np.array([float(r["y_m"]) for r in rows])
    inside = (y > -0.9e-3) & (y < -0.1e-3)
    assert -7.5e5 < mom[inside].mean() < -6.0e5
    assert (out / "elements.vtu").read_text().count("J_T") >= 1


def test_field_case_file_with_override(tmp_path):
    r = ferrox("field", str(ROOT / "cases" / "soft_iron.toml"), "--out", str(tmp_path / "run"),
               "--set", "blocks.0.cells=[4, 4, 4]")
    assert r.returncode == 0, r.stderr
    resolved = (tmp_path / "run" / "case.resolved.toml").read_text()
    assert "cells = [\n    4," in resolved or "cells = [4, 4, 4]" in resolved
    assert (tmp_path / "run" / "line_axis_B.png").exists()
    assert (tmp_path / "run" / "plane_side.vtu").exists()


@pytest.mark.parametrize("override, message", [
    ("blocks.0.chi=-3", "blocks.0.chi"),
    ("blocks.0.cells=[0, 2, 2]", "blocks.0.cells"),
    ("magnets.0.size=[0.01, -1, 0.01]", "magnets.0.size"),
    ("solver.method='fast'", "solver.method"),
    ("blocks.0.colour=2", "blocks.0.colour"),
    # names become file names in the run folder: no path, no hidden file
    ("lines.0.name='../../escape'", "lines.0.name"),
    ("planes.0.name='a/b'", "planes.0.name"),
    # plot components and grids are checked up front, not after the solve
    ("lines.0.plot=['Bq']", "lines.0.plot"),
    ("planes.0.plot='Q'", "planes.0.plot"),
    ("planes.0.shape=[0, 5]", "planes.0.shape"),
    ("planes.0.v=[0, 0, 0]", "planes.0"),
    # a boolean is not a number
    ("solver.tolerance=true", "solver.tolerance"),
    ("magnets.0.size=[0.01, true, 0.01]", "magnets.0.size"),
])
def test_bad_case_values_are_named(tmp_path, override, message):
    r = ferrox("field", str(ROOT / "cases" / "soft_iron.toml"), "--out", str(tmp_path / "bad"), "--set", override)
    assert r.returncode == 2
    assert message in r.stderr, r.stderr
    assert not (tmp_path / "bad").exists()  # refused before any work


def test_line_names_must_differ(tmp_path):
    case = (ROOT / "cases" / "soft_iron.toml").read_text()
    lines = case[case.index("[[lines]]"):case.index("[[planes]]")]
    (tmp_path / "case.toml").write_text(case + "\n" + lines)
    r = ferrox("field", str(tmp_path / "case.toml"), "--out", str(tmp_path / "bad"))
    assert r.returncode == 2
    assert "more than once" in r.stderr and "axis" in r.stderr, r.stderr
    assert not (tmp_path / "bad").exists()


def test_paths_that_are_not_case_files_or_folders_are_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    r = ferrox("run", str(ROOT / "cases" / "soft_iron.toml"), "--out", str(tmp_path / "file"))
    assert r.returncode == 2 and "--out" in r.stderr and "Traceback" not in r.stderr, r.stderr
    r = ferrox("run", str(tmp_path))
    assert r.returncode == 2 and "not a file" in r.stderr and "Traceback" not in r.stderr, r.stderr
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00 title = 1")
    r = ferrox("run", str(tmp_path / "bin.toml"))
    assert r.returncode == 2 and "UTF-8" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_overlap_in_case_file_is_refused(tmp_path):
    r = ferrox("field", str(ROOT / "cases" / "soft_iron.toml"), "--out", str(tmp_path / "bad"),
               "--set", "blocks.0.center=[0, 0, 0.005]")
    assert r.returncode == 2
    assert "overlap" in r.stderr


def test_cases_lists_builtins():
    r = ferrox("cases")
    assert r.returncode == 0 and "thesis_check" in r.stdout


def test_element_set_from_csv_file(tmp_path):
    # a row of steel balls (spheres) beside a magnet, given as a particle file
    (tmp_path / "balls.csv").write_text("x_m,y_m,z_m,size_m,chi\n0,0,0.0080,0.001,999\n0,0,0.0091,0.001,999\n")
    (tmp_path / "case.toml").write_text(
        'title = "balls"\n'
        '[[magnets]]\ncenter = [0, 0, 0]\nsize = [0.01, 0.01, 0.01]\npolarization = [0, 0, 0.3]\n'
        '[[element_sets]]\nname = "balls"\nshape = "sphere"\nfile = "balls.csv"\n')
    r = ferrox("field", str(tmp_path / "case.toml"), "--out", str(tmp_path / "run"))
    assert r.returncode == 0, r.stderr
    import json
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    fz = summary["bodies"]["balls"]["force_N"][2]
    assert fz < 0  # pulled towards the magnet
    assert (tmp_path / "run" / "elements.vtu").exists()
    # a cell that is not a number is named by column and row
    (tmp_path / "balls.csv").write_text("x_m,y_m,z_m,size_m,chi\n0,0,0.0080,0.001,abc\n")
    r = ferrox("field", str(tmp_path / "case.toml"), "--out", str(tmp_path / "bad"))
    assert r.returncode == 2 and "'chi' row 1" in r.stderr, r.stderr


def test_a_run_stopped_on_a_signal_names_its_checkpoint_and_exits_128_plus_the_signal(tmp_path, monkeypatch, capsys):
    # SIGTERM during a run: it stopped at a step with a checkpoint (ferrox.interrupt); the
    # command says where and how to continue, with the shell's status for the signal
    import signal
    import ferrox.cli as cli
    from ferrox.interrupt import RunInterrupted

    def stopped(args):
        raise RunInterrupted(42, tmp_path / "checkpoint.npz", signal.SIGTERM)

    monkeypatch.setattr(cli, "_cmd_resume", stopped)
    assert cli.main(["resume", str(tmp_path)]) == 128 + 15
    err = capsys.readouterr().err
    assert "SIGTERM at step 42" in err and f"ferrox resume {tmp_path}" in err, err


def test_an_interrupted_command_says_what_is_kept_and_exits_130(tmp_path, monkeypatch, capsys):
    # Ctrl-C during a run: no traceback, the resume command for the folder, the shell's
    # exit status for SIGINT (128 + 2)
    import ferrox.cli as cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_cmd_resume", interrupted)
    assert cli.main(["resume", str(tmp_path)]) == 130
    err = capsys.readouterr().err
    assert f"ferrox resume {tmp_path}" in err and "last checkpoint" in err
