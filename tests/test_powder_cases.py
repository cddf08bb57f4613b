"""The thesis's powder cases through `ferrox run`, at small sizes (the full runs are in
docs/validation.md)."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from ferrox.cli import main
from ferrox.config import CaseError, load_case

ROOT = Path(__file__).resolve().parents[1]


def test_case_files_are_the_builtins():
    for name in ("steel_balls", "bonded_magnet"):
        a = (ROOT / "cases" / f"{name}.toml").read_text()
        b = (ROOT / "python" / "ferrox" / "cases" / "files" / f"{name}.toml").read_text()
        assert a == b, f"cases/{name}.toml and the built-in copy differ"


def _series(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def test_bonded_magnet_small_orients_faster_with_friction(tmp_path):
    out = tmp_path / "bm"
    rc = main(["run", str(ROOT / "cases" / "bonded_magnet.toml"), "--out", str(out),
               "--set", "particles.count=250", "--set", "container.size=[0.0015, 0.0015]",
               "--set", "run.steps=300", "--set", "sweep.friction=[0.0, 1.0]", "--set", "surface_map.shape=[11, 11]"])
    assert rc == 0
    s = _series(out / "series.csv")
    assert {"time_s", "mean_My_T", "friction"} <= set(s)
    summary = json.loads((out / "summary.json").read_text())
    runs = {r["friction"]: r for r in summary["runs"]}
    # random initial directions: mean J_y starts near 0 (|mean| < 3 sigma of 250 random unit
    # vectors times 0.5 T) and grows towards the field
    t0 = s["time_s"] == 0
    assert np.all(np.abs(s["mean_My_T"][t0]) < 3 * 0.5 / np.sqrt(3 * 250))
    for mu in (0.0, 1.0):
        assert runs[mu]["final_mean_Jy_T"] > 0.1
    # the thesis's finding (Fig. 4.10): friction damps the swing, so the powder lines up faster
    assert runs[1.0]["final_mean_Jy_T"] > runs[0.0]["final_mean_Jy_T"]
    for f in ("particles_mu0.pvd", "surface_Bz_mu1.csv", "surface_Bz_mu1.png", "series_mean_My_T.png", "bed.npz"):
        assert (out / f).exists(), f
    assert "std_Bz_T" in runs[1.0]["surface_map"]


def test_steel_balls_small_rise_to_the_magnet(tmp_path):
    out = tmp_path / "sb"
    rc = main(["run", "steel_balls", "--out", str(out), "--set", "particles.count=150",
               "--set", "container.radius=0.003", "--set", "run.steps=1500", "--set", "run.output_every=250",
               "--set", "run.views_at=[0.0, 0.006]"])
    assert rc == 0
    s = _series(out / "series.csv")
    # the balls jump: the highest ball rises from the bed towards the magnet 5 mm above it
    assert s["max_z_m"][-1] > s["max_z_m"][0] + 1e-3
    # they are magnetized along the magnet's (vertical) field
    assert s["mean_Jz_T"][0] > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"][0]["clusters"]["count"] >= 1
    t = summary["runs"][0]["timings_s"]
    assert t["solves"] >= 1 and t["magnetic_force_s"] > 0
    assert (out / "top_0000000.png").exists() and (out / "side_0001500.png").exists()


def test_powder_case_errors_name_the_field(tmp_path):
    with pytest.raises(CaseError, match="magnetization"):
        load_case(ROOT / "cases" / "steel_balls.toml", ["magnetization.chi=-1"])
    with pytest.raises(CaseError, match="container"):
        load_case(ROOT / "cases" / "bonded_magnet.toml", ["container.shape='cylinder'"])
    with pytest.raises(CaseError, match="particles.count"):
        load_case(ROOT / "cases" / "bonded_magnet.toml", ["particles.count=0"])
    assert main(["run", str(ROOT / "cases" / "steel_balls.toml"), "--set", "run.dt=-1", "--out", str(tmp_path / "x")]) == 2
    # values checked in the schema, before the bed is prepared (these used to fail only after
    # it, or after a whole run)
    with pytest.raises(CaseError, match="sweep.friction"):
        load_case(ROOT / "cases" / "bonded_magnet.toml", ["sweep.friction=[0.5, -1.0]"])
    with pytest.raises(CaseError, match="direction"):
        load_case(ROOT / "cases" / "steel_balls.toml", ["magnets.0.direction=[0, 0, 0]"])
    with pytest.raises(CaseError, match="surface_map.shape"):
        load_case(ROOT / "cases" / "bonded_magnet.toml", ["surface_map.shape=[0, -3]"])
    with pytest.raises(CaseError, match="views_at"):
        load_case(ROOT / "cases" / "steel_balls.toml", ["run.views_at=[-1, 0.01]"])
    with pytest.raises(CaseError, match="particles.count"):
        load_case(ROOT / "cases" / "steel_balls.toml", ["particles.count=true"])
    with pytest.raises(CaseError, match="particles.diameter = 0.01 m does not fit"):
        load_case(ROOT / "cases" / "steel_balls.toml", ["particles.diameter=0.01"])
    # a field of the other kind of particle or container is refused, not ignored
    with pytest.raises(CaseError, match="chi and saturation are for soft particles"):
        load_case(ROOT / "cases" / "bonded_magnet.toml", ["magnetization.chi=5.0"])
    with pytest.raises(CaseError, match="radius = 0.01 is for a cylinder"):
        load_case(ROOT / "cases" / "bonded_magnet.toml", ["container.radius=0.01"])
    # the held compression (a bool, and only with a force to hold)
    assert load_case(ROOT / "cases" / "bonded_magnet.toml", ["bed.compress_hold=true"]).bed.compress_hold
    with pytest.raises(CaseError, match="compress_hold"):
        load_case(ROOT / "cases" / "bonded_magnet.toml", ["bed.compress_hold='yes'"])
    with pytest.raises(CaseError, match="compress_hold = true needs compress_force > 0"):
        load_case(ROOT / "cases" / "steel_balls.toml", ["bed.compress_hold=true"])


def _assert_same_outputs(whole, cut):
    """The two run folders' series and last particle file are the same bit for bit."""
    assert (whole / "series.csv").read_text() == (cut / "series.csv").read_text()
    import meshio
    pa = meshio.read(whole / "particles_0000600.vtu").points
    pb = meshio.read(cut / "particles_0000600.vtu").points
    assert np.array_equal(pa, pb)


def test_resume_continues_bit_for_bit(tmp_path):
    from ferrox.powdercase import _Stopped, run_powder_case
    overrides = ["particles.count=120", "container.radius=0.0025", "run.steps=600", "run.output_every=100",
                 "run.checkpoint_every=200", "run.views_at=[0.0]"]
    case = load_case(ROOT / "cases" / "steel_balls.toml", overrides)
    run_powder_case(case, tmp_path / "whole", echo=lambda m: None)
    with pytest.raises(_Stopped):
        run_powder_case(case, tmp_path / "cut", echo=lambda m: None, stop_after=300)
    assert (tmp_path / "cut" / "checkpoint.npz").exists()
    assert main(["resume", str(tmp_path / "cut")]) == 0
    assert not (tmp_path / "cut" / "checkpoint.npz").exists()
    _assert_same_outputs(tmp_path / "whole", tmp_path / "cut")


def test_a_signal_stops_the_run_with_its_checkpoint_and_resume_continues_bit_for_bit(tmp_path, signal_at_first_line):
    # Ctrl-C during a powder run (sent by its first log line): it stops at its next recording
    # boundary with a checkpoint there; resumed, its outputs are the uninterrupted run's
    import signal
    from ferrox.interrupt import RunInterrupted
    from ferrox.powdercase import run_powder_case
    overrides = ["particles.count=120", "container.radius=0.0025", "run.steps=600", "run.output_every=100",
                 "run.checkpoint_every=1000", "run.views_at=[0.0]"]
    case = load_case(ROOT / "cases" / "steel_balls.toml", overrides)
    run_powder_case(case, tmp_path / "whole", echo=lambda m: None)
    with pytest.raises(RunInterrupted) as e:
        run_powder_case(case, tmp_path / "cut", echo=signal_at_first_line(signal.SIGINT))
    assert e.value.signum == signal.SIGINT and e.value.step == 100
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert "stopped on SIGINT at step 100" in (tmp_path / "cut" / "log.txt").read_text()
    assert main(["resume", str(tmp_path / "cut")]) == 0
    _assert_same_outputs(tmp_path / "whole", tmp_path / "cut")


def test_chain_structure_counts_radial_walls_and_reads_no_preference_on_a_lattice():
    from ferrox.powdercase import chain_structure
    r = 0.25e-3
    d = 2 * r
    # seven radial lines of 9 touching balls each (from 3 diameters out) in the top layer and
    # a vertical chain hanging under the centre (its bonds are not horizontal, so they are left
    # out): 7 chains, every horizontal bond radial
    lines = [np.array([[(3 + k) * d * np.cos(2 * np.pi * m / 7), (3 + k) * d * np.sin(2 * np.pi * m / 7), 0.0]
                       for k in range(9)]) for m in range(7)]
    hanging = np.array([[0.0, 0.0, -k * d] for k in range(1, 4)])
    x = np.concatenate(lines + [hanging])
    s = chain_structure(x, r, (0.0, 0.0, 0.01))
    assert s["chains"] == 7 and s["chain_sizes"] == [9] * 7
    assert s["mean_abs_cos_to_radial"] == pytest.approx(1.0, abs=1e-12)
    assert s["radial_share"] == 1.0 and s["bonds"] == 7 * 8
    assert s["walls_azimuthal_mode"] == 7 and s["walls_mode_amplitude"] == pytest.approx(1.0, abs=1e-12)
    # a square lattice disc of touching balls: bonds along x and y, whose |cos| to the radial
    # direction averages 2 / pi over the disc (the value for no preferred direction); the
    # disc's finite rings make it differ by O(1 / sqrt(bonds)) ~ 0.01
    g = np.arange(-30, 31) * d
    X, Y = np.meshgrid(g, g)
    keep = X ** 2 + Y ** 2 <= (30 * d) ** 2
    lat = np.column_stack([X[keep], Y[keep], np.zeros(keep.sum())])
    s = chain_structure(lat, r, (0.0, 0.0, 0.01))
    assert s["bonds"] > 4000
    assert s["mean_abs_cos_to_radial"] == pytest.approx(2 / np.pi, abs=0.02)
    assert s["radial_share"] == pytest.approx(1 / 3, abs=0.03)
    # a lattice has its fourfold modes (4, 8, ...) only, well below a wall's amplitude of 1
    assert s["walls_azimuthal_mode"] % 4 == 0 and s["walls_mode_amplitude"] < 0.2
