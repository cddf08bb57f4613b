"""Output writers. Every file is written to a temporary name in its folder and renamed into
place, so a reader never sees a half-written file."""

from .atomic import atomic_path, write_text
from .table import write_csv
from .vtk import write_cuboids_vtu, write_points_vtp

__all__ = ["atomic_path", "write_text", "write_csv", "write_cuboids_vtu", "write_points_vtp"]
