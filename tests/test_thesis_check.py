"""Thesis Sec. 2.2.3: MoM (150 iron cells, depth 1 m) <> an independent 2-D FEM solution
(scikit-fem, A_z, quadratic triangles, A = 0 on a box of half-width 60 mm) computed here.
"""

import numpy as np
import pytest

from ferrox.cases import thesis_check
from ferrox.fieldcase import build_system
from ferrox.validation.fem2d import thesis_check_fem


def test_hy_along_line_matches_2d_fem():
    case = thesis_check()
    system, _, _ = build_system(case)
    sol = system.solve()
    x = case.lines[0].start[0]
    # sample away from the material interfaces (y = -1, 0, 1 mm), where H_y jumps
    y = np.concatenate([np.linspace(-3e-3, -1.1e-3, 20), np.linspace(-0.9e-3, -0.1e-3, 9),
                        np.linspace(1.1e-3, 4e-3, 20)])
    hy = sol.H(np.column_stack([np.full_like(y, x), y, np.zeros_like(y)]))[:, 1]
    fem = thesis_check_fem(y, x=x, h=0.1e-3)
    scale = np.abs(fem).max()
    err = np.abs(hy - fem) / scale
    # Inside the magnet and in the air (these points skip the iron itself) the two agree to
    # 5.5e-4 of the peak |H_y| (measured 2026-12-21 at this FEM mesh; docs/validation.md's table,
    # on another point set and a finer FEM, has 1.8e-2 at the thesis's 150 cells). The residual
    # is the MoM's 150-cell discretization of the iron, the FEM mesh and box, and the 1 m depth
    # (z leakage) of the 3-D model; the bound is 2e-3, a few times the FEM's own ~4e-4 (below).
    assert err.max() < 2e-3, err.max()
    inside = (y > -1e-3) & (y < 0)
    # Inside the magnet the two agree to 1.3e-4 here (MoM -679523 A/m, FEM -679611). Between
    # this mesh and point set and those of docs/validation.md (FEM -679323, MoM -679427) the FEM
    # moves by 4e-4 and the MoM by 1.4e-4, so 1e-3 is 2.5x the reference's own spread. The
    # thesis saw FEM slightly larger there and ascribed it to z leakage; at 1 m depth that
    # leakage is below this agreement, so it is not resolved here.
    assert np.mean(hy[inside]) == pytest.approx(np.mean(fem[inside]), rel=1e-3)
