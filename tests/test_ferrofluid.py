"""Ferrofluid (WLSM + MoM): the force density against an independent reference, the surface
traction in the free-surface pressure, the dome case end to end (outputs, resume bit for bit),
bad input refused."""

from pathlib import Path

import numpy as np
import pytest

import ferrox as fx
from ferrox.cli import main
from ferrox.config import load_case
from ferrox.fluidcase import run_fluid_case
from ferrox.validation.ferrofluid import slab
from ferrox.validation.reference import aharoni_dz

ROOT = Path(__file__).resolve().parents[1]
SMALL_DOME = ["--set", "geometry.container_radius=0.006", "--set", "geometry.depth=0.002",
              "--set", "geometry.wall_height=0.005", "--set", "fluid.spacing=0.0005",
              "--set", "magnetics.magnet_gap=0.003", "--set", "magnetics.voxel=0.001",
              "--set", "run.t_end=0.004", "--set", "run.output_every=0.001", "--set", "run.checkpoint_every=4"]


def test_total_force_against_the_reaction_on_the_magnet():
    mag = fx.CuboidMagnet(center=(0, 0, 0), size=(0.01,) * 3, polarization=(0, 0, 0.3))
    m = fx.FerrofluidMagnetics([mag], chi=0.5, solve="direct")
    x, a = slab((12, 12, 4), 1e-3, 0.003)
    c = fx.ferrofluid_force_check(m, x, a, spacing=1e-3)
    ref = c["reference"][2]
    assert ref < 0  # pulled toward the magnet
    # each element in the field of all others: the reference to quadrature accuracy
    assert c["elementwise"][2] / ref == pytest.approx(1.0, abs=1e-3)
    # the Kelvin density + normal traction as the projection sees the body (to half a spacing
    # beyond the outer particles): +8.3 % at 4 layers, converging at an observed order of ~0.6
    # (crates/ferrox-coupling/tests/ferrofluid.rs, docs/validation.md)
    fluid = (c["kelvin_volume"] + c["kelvin_half_layer"] + c["kelvin_traction"])[2]
    assert abs(fluid / ref - 1) < 0.10
    # the thesis's grad(M . H_i) = grad(mu0 |M|^2 (1/chi + 1/3)) is 2 (1 + chi/3) times the
    # Kelvin density's grad(mu0 |M|^2 / (2 chi)) through the same fit, with no traction: that
    # factor times the Kelvin volume terms to rounding (measured 9e-16), 2.19x the reference
    chi = 0.5
    kelvin_inside = (c["kelvin_volume"] + c["kelvin_half_layer"])[2]
    assert c["thesis"][2] == pytest.approx(2 * (1 + chi / 3) * kelvin_inside, rel=1e-12)
    assert c["thesis"][2] / ref > 2.0


def test_surface_pressure_carries_the_magnetic_normal_traction():
    # one step from rest of a flat layer without gravity in a uniform vertical field. The
    # pressure is linear in its data: P = L(phi) + D(P_surface), phi the force potential
    # (Kelvin: mu0 |M|^2 / (2 chi); thesis: c times that, c = 2 (1 + chi/3)) and D the
    # free-surface condition's answer. The thesis's model imposes no traction, so
    # P_kelvin - P_thesis / c = D(-mu0 M_n^2 / 2): at the top surface, minus the traction.
    h, chi = 0.5e-3, 0.5
    xf = fx.fluid_block((0, 0, 0), (0.008, 0.008, 0.002), h)
    walls = fx.box_walls((0, 0, 0), (0.008, 0.008, 0.002), h, layers=3)
    H0 = 1e5
    res = {}
    for model in ("kelvin", "thesis"):
        m = fx.FerrofluidMagnetics(applied_H=(0, 0, H0), chi=chi, solve="direct", force=model)
        sim = fx.FluidSimulation(xf, walls, spacing=h, density=1000.0, viscosity=1e-3, gravity=(0, 0, 0),
                                 dt=1e-5, radius_factor=3.1, magnetics=m)
        sim.run(1)
        res[model] = (sim.pressure.copy(), sim.magnetization.copy(), sim.surface.copy())
    p_k, m_k, srf = res["kelvin"]
    p_t, m_t, _ = res["thesis"]
    np.testing.assert_array_equal(m_k, m_t)  # the same magnetic solve
    # the top face away from the side walls (particle identities kept: select on the lattice)
    top = (xf[:, 2] > 0.002 - h) & (np.abs(xf[:, 0] - 0.004) < 0.0015) & (np.abs(xf[:, 1] - 0.004) < 0.0015)
    assert srf[top].all()
    mz = m_k[top, 2]
    # the layer's mean against the prism's magnetometric factor (Aharoni 1998, D_z = 0.651 for
    # 8 x 8 x 2 mm): chi H0 / (1 + chi D_z) is exact to first order in chi, its second-order
    # term (the spread of the point factor over the prism) small at chi 0.5: measured +0.35 %
    assert m_k[:, 2].mean() == pytest.approx(chi * H0 / (1 + chi * aharoni_dz(4, 4, 1)), rel=0.01)
    # the top face's centre lies between the slab value chi H0 / (1 + chi) and the mean (measured
    # +7.7 % above the slab value, -5.2 % below the mean)
    assert chi * H0 / (1 + chi) < mz.mean() < m_k[:, 2].mean()
    c = 2 * (1 + chi / 3)
    trac = fx.MU0 * mz ** 2 / 2
    # 2 %: the traction varies by a few % over the face (more toward its edges); D, harmonic,
    # carries those variations into the fluid with vertical gradients of that order, which
    # move the surface particles' value from the condition's (imposed h/2 above them) by ~1 %
    np.testing.assert_allclose((p_k - p_t / c)[top], -trac, rtol=0.02)


def test_dome_case_runs_rises_and_resumes_bit_for_bit(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    assert main(["run", "ferrofluid_dome_coarse", "--out", str(full), *SMALL_DOME]) == 0
    for f in ("series.csv", "fluid.pvd", "center_height.png", "summary.json", "fluid_00004.vtu"):
        assert (full / f).exists(), f
    assert list(full.glob("section_*.png"))
    s = np.genfromtxt(full / "series.csv", delimiter=",", names=True)
    assert {"time_s", "center_height_m"} <= set(s.dtype.names)
    assert s["center_height_m"][0] == pytest.approx(0.0, abs=1e-12)
    # the magnet pulls the fluid down at the axis, the pressure it raises there lifts the
    # surface: the centre rises from the first output on
    assert np.all(s["center_height_m"][1:] > 0)
    import meshio
    v = meshio.read(full / "fluid_00004.vtu")
    assert "magnetic_force_density_N_per_m3" in v.point_data and "magnetization_A_per_m" in v.point_data
    assert np.abs(v.point_data["magnetic_force_density_N_per_m3"]).max() > 0
    # interrupted after 6 steps (a checkpoint at step 4), resumed: the same outputs
    case = load_case(ROOT / "cases" / "ferrofluid_dome_coarse.toml",
                     [a for a in SMALL_DOME if a != "--set"])
    r = run_fluid_case(case, part, echo=lambda m: None, stop_after=6)
    assert r["status"] == "interrupted"
    assert main(["resume", str(part)]) == 0
    assert (full / "series.csv").read_text() == (part / "series.csv").read_text()
    w = meshio.read(part / "fluid_00004.vtu")
    assert np.array_equal(v.points, w.points)


@pytest.mark.parametrize("kwargs, field", [
    ({"chi": 0.0}, "chi"),
    ({"chi": 0.5, "solve": "fast"}, "solve"),
    ({"chi": 0.5, "solve": "grouped"}, "voxel"),
    ({"chi": 0.5, "solve": "direct", "force": "maxwell"}, "force"),
    ({"chi": 0.5, "solve": "direct", "every": 0}, "every"),
    ({"chi": 0.5, "solve": "grouped", "voxel": 1e-3, "grouping": "cic"}, "grouping"),
    ({"chi": 0.5, "solve": "direct", "grouping": "smooth"}, "grouping"),
])
def test_bad_magnetics_input_names_the_field(kwargs, field):
    mag = fx.CuboidMagnet(center=(0, 0, -0.01), size=(0.01,) * 3, polarization=(0, 0, 0.3))
    with pytest.raises(ValueError, match=field):
        fx.FerrofluidMagnetics([mag], **kwargs)


def test_voxel_below_spacing_is_refused():
    mag = fx.CuboidMagnet(center=(0, 0, -0.01), size=(0.01,) * 3, polarization=(0, 0, 0.3))
    m = fx.FerrofluidMagnetics([mag], chi=0.5, voxel=1e-4)
    with pytest.raises(ValueError, match="voxel"):
        fx.FluidSimulation(fx.fluid_block((0, 0, 0), (0.004, 0.004, 0.002), 5e-4), spacing=5e-4, magnetics=m)


@pytest.mark.parametrize("override, field", [
    ("magnetics.mu_r=0.5", "mu_r"),
    ("geometry.depth=0.0047", "depth"),
    ("magnetics.force='maxwell'", "force"),
    ("magnetics=null", "magnetics"),
    ("magnetics.partial_near=5", "partial_near"),
    ("magnetics.magnets.0.direction=[0, 0, 0]", "direction"),
])
def test_bad_dome_case_is_refused_before_work(tmp_path, capsys, override, field):
    out = tmp_path / "bad"
    assert main(["run", "ferrofluid_dome_coarse", "--out", str(out), "--set", override]) == 2
    assert field in capsys.readouterr().err
    assert not out.exists()


def test_magnet_inside_the_fluid_is_refused_before_the_run_folder(tmp_path):
    import tomllib
    data = tomllib.loads((ROOT / "cases" / "ferrofluid_dome_coarse.toml").read_text())
    del data["magnetics"]["magnet_gap"]
    data["magnetics"]["magnets"][0]["center"] = [0.0, 0.0, 0.002]  # in the 5 mm layer
    case = load_case(data)
    with pytest.raises(ValueError, match=r"magnetics\.magnets\.0 .*overlaps"):
        run_fluid_case(case, tmp_path / "bad", echo=lambda m: None)
    assert not (tmp_path / "bad").exists()


HELD = [a for a in SMALL_DOME if a != "--set" and not a.startswith("run.")] + [
    "run.dt=2e-5", "run.output_every=0.0005", "magnetics.every=1000"]


def _run(tmp_path, name, extra, stop_after=None):
    case = load_case(ROOT / "cases" / "ferrofluid_dome_coarse.toml", HELD + extra)
    return run_fluid_case(case, tmp_path / name, echo=lambda m: None, stop_after=stop_after)


def test_displacement_criterion_holds_the_magnetization_and_resumes_bit_for_bit(tmp_path):
    # a vanishing displacement bound solves at every step: the same run as every = 1
    short = ["run.t_end=0.0002", "run.checkpoint_every=1000"]
    a = _run(tmp_path, "every1", short + ["magnetics.every=1"])
    b = _run(tmp_path, "tiny", short + ["magnetics.resolve_displacement=1e-12"])
    assert a["magnetics"]["solves"] == b["magnetics"]["solves"] == a["steps"] == 10
    assert (tmp_path / "every1" / "series.csv").read_text() == (tmp_path / "tiny" / "series.csv").read_text()
    # 0.03 spacings at dt = 2e-5 s: the fluid needs several steps to move that far, so the
    # grouped solution is held between solves (as a field of position), and each solve after
    # a hold measures the change it finds. Bound: the magnetization varies on the scale of
    # the 3 mm gap to the magnet, so a move of 0.03 x 0.5 mm changes it by ~5e-3 at most
    # where it moved, less on average; the field's change must stay below 1e-2
    held = ["run.t_end=0.002", "run.checkpoint_every=30", "magnetics.resolve_displacement=0.03"]
    full = _run(tmp_path, "held", held)
    st = full["magnetics"]
    assert full["steps"] == 100
    assert 1 < st["solves"] < full["steps"] // 3
    assert st["held_updates"] >= 1
    assert 0 < st["hold_change_mean"] <= st["hold_change_max"] < 1e-2
    # interrupted inside a hold (checkpoint at step 30), resumed: the same outputs, so the
    # checkpoint carries the held magnetization and the positions of the last solve
    r = _run(tmp_path, "part", held, stop_after=40)
    assert r["status"] == "interrupted"
    assert main(["resume", str(tmp_path / "part")]) == 0
    assert (tmp_path / "held" / "series.csv").read_text() == (tmp_path / "part" / "series.csv").read_text()


def test_bad_resolve_displacement_is_refused():
    mag = fx.CuboidMagnet(center=(0, 0, -0.01), size=(0.01,) * 3, polarization=(0, 0, 0.3))
    with pytest.raises(ValueError, match="resolve_displacement"):
        fx.FerrofluidMagnetics([mag], chi=0.5, solve="direct", resolve_displacement=-0.1)


def test_partial_cells_accuracy_reaches_the_grouped_solve():
    # a layer 5 mm deep of 1 mm particles under a magnet on 2 mm voxels, its top voxel layer
    # half full (partly filled voxels next to full ones; 6912 voxels, enough for the FFT
    # solve, which the option is for): the partly filled voxels' FFT product with its
    # exact tensors to 6 voxels against 8 (the default) and dense blocks. Bounds: that product
    # is within 5e-6 (near 6) and 5e-7 (near 8) of dense blocks on a cut surface layer
    # (docs/benchmarks.md), so the magnetizations must differ (the option reaches the solve)
    # but by less than 1e-5 of the largest
    mag = fx.CuboidMagnet(center=(0, 0, -0.01), size=(0.01,) * 3, polarization=(0, 0, 0.5))
    x = fx.fluid_block((-0.048, -0.048, 0.0), (0.048, 0.048, 0.005), 1e-3)
    out = {}
    for name, pc in [("dense", None), ("near8", fx.PartialCells()), ("near6", fx.PartialCells(near=6.0))]:
        m = fx.FerrofluidMagnetics([mag], chi=0.5, voxel=2e-3, partial_cells=pc)
        sim = fx.FluidSimulation(x, spacing=1e-3, density=1400.0, magnetics=m, dt=1e-5)
        sim.run(steps=1)
        out[name] = np.array(sim.magnetization)
        assert sim.magnetic_stats()["elements"] > 5000  # above the dense solve's 15,000 unknowns
    scale = np.abs(out["dense"]).max()
    assert scale > 0
    d8 = np.abs(out["near8"] - out["dense"]).max() / scale
    d6 = np.abs(out["near6"] - out["dense"]).max() / scale
    assert 0 < d8 < 1e-5 and 0 < d6 < 1e-5
    assert not np.array_equal(out["near6"], out["near8"])
