"""ferrox: mesh-free simulation of magnetic fluids and magnetic powders.

Magnetostatics by the method of moments (every particle is a magnetized volume element);
powders by the discrete element method; fluids by the weighted-least-squares meshfree method.
SI units; magnetic quantities are named: ``polarization`` J [T], ``magnetization`` M [A/m].
"""

from importlib.metadata import PackageNotFoundError, version

from .dem import (
    BoxWall,
    CylinderWall,
    DEMSimulation,
    LinearSpringDashpot,
    PlaneWall,
    PowderMagnetics,
    Spheres,
    TimestepWarning,
    random_bed,
)
from .fluid import (
    FerrofluidMagnetics,
    FluidSimulation,
    WallParticles,
    box_walls,
    channel_walls,
    cylinder_fluid,
    cylinder_walls,
    droplet,
    ferrofluid_force_check,
    fluid_block,
)
from .magnetics import (
    MU0,
    BoxConductor,
    CircularCoil,
    CuboidMagnet,
    ElementSet,
    MagneticSolution,
    MagneticSystem,
    PartialCells,
    PrecorrectedFFT,
    RectangularCoil,
    SoftBlock,
    SolverError,
    SphereMagnet,
    d_m,
)

try:
    __version__ = version("ferrox")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"

__all__ = [
    "BoxWall", "CylinderWall", "DEMSimulation", "LinearSpringDashpot", "PlaneWall", "PowderMagnetics", "Spheres",
    "TimestepWarning", "random_bed",
    "FerrofluidMagnetics", "FluidSimulation", "WallParticles", "ferrofluid_force_check", "box_walls", "channel_walls", "cylinder_fluid", "cylinder_walls", "droplet", "fluid_block",
    "MU0", "BoxConductor", "CircularCoil", "CuboidMagnet", "ElementSet", "MagneticSolution",
    "MagneticSystem", "PartialCells", "PrecorrectedFFT", "RectangularCoil", "SoftBlock", "SolverError", "SphereMagnet", "__version__", "d_m",
]
