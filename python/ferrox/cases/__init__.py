"""Built-in cases from the thesis, each a function returning a validated case."""

from __future__ import annotations

from ..config import FieldCase, load_case


def thesis_check() -> FieldCase:
    """Thesis Sec. 2.2.3 check case (compared there with 2-D FEM, FEMM).

    A linear permanent magnet 6 mm (x) by 1 mm (y), B_r = 1 T along +y (H_c = 795775 A/m),
    one element; an iron piece (mu_r = 3000) of the same size on top of it, split into
    0.2 mm x 0.2 mm cells (30 x 5 = 150); depth 1 m along z to imitate a 2-D problem. The
    evaluation line A-B runs along y through both pieces at x = 0.1 mm, through the
    centres of a column of iron cells (at x = 0 it would run along cell faces, where the
    piecewise-constant magnetization makes H jump). The thesis gives the
    sizes as "1 mm x 6 mm" without an orientation; we lay both pieces flat, magnetized through
    their 1 mm thickness, the iron resting on the magnet's pole face.
    """
    return load_case({
        "title": "Thesis Sec. 2.2.3: magnet + iron (mu_r 3000), depth 1 m",
        "magnets": [{"name": "magnet", "center": [0.0, -0.0005, 0.0], "size": [0.006, 0.001, 1.0],
                     "coercivity": 795775.0, "direction": [0.0, 1.0, 0.0]}],
        "blocks": [{"name": "iron", "center": [0.0, 0.0005, 0.0], "size": [0.006, 0.001, 1.0],
                    "chi": 2999.0, "cells": [30, 5, 1]}],
        "lines": [{"name": "A-B", "start": [0.0001, -0.003, 0.0], "end": [0.0001, 0.004, 0.0], "points": 701,
                   "plot": ["Hy"]}],
        "planes": [{"name": "xy", "origin": [-0.008, -0.005, 0.0], "u": [0.016, 0.0, 0.0],
                    "v": [0.0, 0.011, 0.0], "shape": [161, 111], "plot": "|B|"}],
    })


def _case_file(name: str):
    from pathlib import Path

    here = Path(__file__).resolve().parent / "files" / f"{name}.toml"
    return load_case(here)


def steel_balls():
    """Thesis Sec. 4.1: 968 steel balls (mu_r 1000) jump to a 10 mm cube magnet and form chains."""
    return _case_file("steel_balls")


def bonded_magnet():
    """Thesis Sec. 4.2: 3146 magnetized particles in a die turned by 0.5 T, friction swept."""
    return _case_file("bonded_magnet")


def dam_break():
    """3-D dam break vs Martin & Moyce 1952 (WLSM fluid, a / 10 resolution)."""
    return _case_file("dam_break")


def hydrostatic_tank():
    """A tank of water at rest for 1 s: hydrostatic pressure (WLSM fluid)."""
    return _case_file("hydrostatic_tank")


def droplet():
    """A free droplet oscillating in its n = 2 mode vs Lamb's period (WLSM fluid)."""
    return _case_file("droplet")


def ferrofluid_dome():
    """Thesis Sec. 3.2: a 5 mm ferrofluid layer rises into a dome over a cube magnet (0.5 mm spacing)."""
    return _case_file("ferrofluid_dome")


def ferrofluid_dome_coarse():
    """The demo: the ferrofluid dome at 1 mm spacing (25,000 particles, a few minutes)."""
    return _case_file("ferrofluid_dome_coarse")


def ferrofluid_study_base():
    """Thesis Sec. 3.3: one case of the depth x gap study (coarse: 40 mm cylinder, 0.5 mm spacing)."""
    return _case_file("ferrofluid_study_base")


# parameter studies for `ferrox sweep NAME` (study files, not cases)
STUDIES = {"ferrofluid_study": __import__("pathlib").Path(__file__).resolve().parent / "files" / "ferrofluid_study.toml"}

BUILTIN = {"ferrofluid_dome_coarse": ferrofluid_dome_coarse, "ferrofluid_dome": ferrofluid_dome,
           "ferrofluid_study_base": ferrofluid_study_base,
           "thesis_check": thesis_check, "steel_balls": steel_balls, "bonded_magnet": bonded_magnet,
           "dam_break": dam_break, "hydrostatic_tank": hydrostatic_tank, "droplet": droplet}

__all__ = ["BUILTIN", "STUDIES", "ferrofluid_study_base", "bonded_magnet", "dam_break", "droplet", "ferrofluid_dome", "ferrofluid_dome_coarse", "hydrostatic_tank", "steel_balls", "thesis_check"]
