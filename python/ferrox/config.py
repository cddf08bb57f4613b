"""Case-file schema (TOML), validated before any work starts.

Each field declares its unit and bounds once; the error for a bad value names the field's
dotted path, the value and what is allowed. Unknown keys are errors, not silently ignored.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


def _all_positive(v: list[float]) -> list[float]:
    if any(x <= 0 for x in v):
        raise ValueError(f"all edge lengths must be > 0, got {v}")
    return v


def _grid_shape(v: list[int]) -> list[int]:
    if any(x < 2 for x in v):
        raise ValueError(f"a grid needs at least 2 points along each edge, got {v}")
    return v


def _file_name(v: str) -> str:
    # a line's or plane's name becomes part of its output files' names in the run folder
    if not v or v.startswith(".") or not all(c.isalnum() or c in "_-." for c in v):
        raise ValueError(f"{v!r} is not usable in a file name: letters, digits, '_', '-' and '.' only, not starting with '.'")
    return v


# components a line or plane can plot (fieldcase._COMPONENTS computes them)
Component = Literal["Bx", "By", "Bz", "Hx", "Hy", "Hz", "|B|", "|H|"]

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Size3 = Annotated[list[float], Field(min_length=3, max_length=3), AfterValidator(_all_positive)]
GridShape = Annotated[list[int], Field(min_length=2, max_length=2), AfterValidator(_grid_shape)]
FileName = Annotated[str, AfterValidator(_file_name)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class MagnetSpec(_Strict):
    """A permanent cuboid magnet. Give ``polarization`` [T], or ``remanence`` [T] or
    ``coercivity`` [A/m] together with ``direction``."""
    name: str = "magnet"
    center: Vec3 = Field(description="centre [m]")
    size: Size3 = Field(description="edge lengths [m]")
    polarization: Vec3 | None = Field(None, description="J [T]")
    remanence: float | None = Field(None, description="B_r [T]")
    coercivity: float | None = Field(None, description="H_c [A/m], B_r = mu0 H_c")
    direction: Vec3 | None = Field(None, description="magnetization direction (normalized)")

    @model_validator(mode="after")
    def _one_strength(self):
        given = [self.polarization is not None, self.remanence is not None, self.coercivity is not None]
        if sum(given) != 1:
            raise ValueError("give exactly one of polarization, remanence or coercivity")
        if (self.remanence is not None or self.coercivity is not None) and self.direction is None:
            raise ValueError("remanence/coercivity need a direction")
        if self.direction is not None and not any(self.direction):
            raise ValueError(f"direction = {self.direction}: must be a non-zero vector")
        return self


class ConductorSpec(_Strict):
    name: str = "conductor"
    center: Vec3 = Field(description="centre [m]")
    size: Size3 = Field(description="edge lengths [m]")
    current_density: Vec3 = Field(description="J [A/m^2]")


class CoilSpec(_Strict):
    name: str = "coil"
    kind: Literal["circular", "rectangular"]
    center: Vec3 = Field(description="centre [m]; the coil lies in the plane z = center[2]")
    current: float = Field(description="total current (ampere-turns) [A], counter-clockwise about +z")
    width: float = Field(gt=0, description="in-plane conductor width [m]")
    height: float = Field(gt=0, description="axial conductor height [m]")
    radius: float | None = Field(None, gt=0, description="mean radius [m] (circular)")
    segments: int = Field(72, ge=3, le=100000, description="straight boxes per turn (circular)")
    inner: list[float] | None = Field(None, min_length=2, max_length=2, description="inner opening [m] (rectangular)")

    @model_validator(mode="after")
    def _kind_fields(self):
        if self.kind == "circular" and self.radius is None:
            raise ValueError("a circular coil needs radius")
        if self.kind == "rectangular" and self.inner is None:
            raise ValueError("a rectangular coil needs inner = [lx, ly]")
        return self


class BlockSpec(_Strict):
    name: str = "block"
    center: Vec3 = Field(description="centre [m]")
    size: Size3 = Field(description="edge lengths [m]")
    chi: float = Field(gt=-1, description="susceptibility (mu_r - 1)")
    cells: list[int] = Field(min_length=3, max_length=3, description="cells along x, y, z")

    @field_validator("cells")
    @classmethod
    def _cells(cls, v):
        if any(c < 1 for c in v):
            raise ValueError(f"all cell counts must be >= 1, got {v}")
        return v


class ElementSetSpec(_Strict):
    """Arbitrary elements (e.g. particles): inline ``centers`` / ``sizes`` / ``chi``, or a
    ``file`` (CSV with a header naming x_m, y_m, z_m, size_m and optionally chi; or .npz with
    arrays centers, sizes, chi), relative to the case file."""
    name: str = "elements"
    shape: Literal["cuboid", "sphere"] = "cuboid"
    file: str | None = None
    centers: list[Vec3] | None = Field(None, description="[m]")
    sizes: list[float] | list[Vec3] | None = Field(None, description="edge lengths or diameters [m]")
    chi: float | list[float] | None = Field(None, description="susceptibility, one or one per element")

    @model_validator(mode="after")
    def _source(self):
        inline = self.centers is not None
        if inline == (self.file is not None):
            raise ValueError("give either file or centers (with sizes and chi)")
        if inline and (self.sizes is None or self.chi is None):
            raise ValueError("inline elements need centers, sizes and chi")
        return self


class LineSpec(_Strict):
    name: FileName
    start: Vec3 = Field(description="[m]")
    end: Vec3 = Field(description="[m]")
    points: int = Field(201, ge=2, le=10_000_000)
    plot: list[Component] = Field(default_factory=lambda: ["Hx", "Hy", "Hz"],
                                  description="components to plot: Bx, By, Bz, Hx, Hy, Hz, |B|, |H|")

    @model_validator(mode="after")
    def _a_line(self):
        if self.start == self.end:
            raise ValueError(f"start = end = {self.start}: a line needs two distinct ends")
        return self


class PlaneSpec(_Strict):
    name: FileName
    origin: Vec3 = Field(description="a corner of the plane [m]")
    u: Vec3 = Field(description="first edge vector [m]")
    v: Vec3 = Field(description="second edge vector [m]")
    shape: GridShape = Field(default_factory=lambda: [81, 81], description="points along u and v")
    plot: Component = Field("|B|", description="component to map: Bx, By, Bz, Hx, Hy, Hz, |B|, |H|")

    @model_validator(mode="after")
    def _a_plane(self):
        a, b = self.u, self.v
        cross = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
        if not any(cross):
            raise ValueError(f"u = {a} and v = {b} span no plane: they must be non-zero and not parallel")
        return self


class SolverSpec(_Strict):
    method: Literal["auto", "dense", "dense-lu", "dense-gmres", "fft", "potential"] = "auto"
    tolerance: float = Field(1e-10, gt=0, lt=1)
    restart: int = Field(40, ge=1, description="GMRES restart length (40 measured fastest on the soft-iron cases)")
    max_iterations: int = Field(3000, ge=1)


class FieldCase(_Strict):
    """A magnetostatic case for ``ferrox field``."""
    kind: Literal["field"] = "field"
    base_dir: str = Field(".", description="folder that relative file paths start from (set to the case file's)")
    title: str = ""
    magnets: list[MagnetSpec] = Field(default_factory=list)
    conductors: list[ConductorSpec] = Field(default_factory=list)
    coils: list[CoilSpec] = Field(default_factory=list)
    blocks: list[BlockSpec] = Field(default_factory=list)
    element_sets: list[ElementSetSpec] = Field(default_factory=list)
    applied_H: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0], description="uniform applied H [A/m]")
    solver: SolverSpec = Field(default_factory=SolverSpec)
    lines: list[LineSpec] = Field(default_factory=list)
    planes: list[PlaneSpec] = Field(default_factory=list)

    @model_validator(mode="after")
    def _something(self):
        if not (self.magnets or self.conductors or self.coils or self.blocks or self.element_sets or any(self.applied_H)):
            raise ValueError("the case has no magnets, conductors, coils, blocks or applied field")
        for what, items in (("lines", self.lines), ("planes", self.planes)):
            # (compared case-blind: on some file systems "Axis" and "axis" are one file)
            names = [x.name.casefold() for x in items]
            dup = sorted({x.name for x in items if names.count(x.name.casefold()) > 1})
            if dup:
                raise ValueError(f"{what} names {dup} appear more than once: each names its own output files")
        return self


class CaseError(ValueError):
    """A case file that does not validate; the message lists every bad field."""


def _format(err: ValidationError, source: str) -> str:
    lines = [f"{source}: invalid case"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"])
        val = e.get("input")
        msg = e["msg"].removeprefix("Value error, ")
        if isinstance(val, dict):
            # a section's own check (the message names its fields): the whole section as the
            # value would bury the message
            lines.append(f"  {loc or 'case'}: {msg}")
        else:
            lines.append(f"  {loc or 'case'} = {val!r}: {msg}")
    return "\n".join(lines)


def set_dotted(data: dict, key: str, value):
    """Applies a ``--set a.b.c=value`` override (list indices allowed: ``blocks.0.chi``)."""
    parts = key.split(".")
    cur = data
    for p in parts[:-1]:
        if isinstance(cur, list):
            cur = cur[int(p)]
        else:
            cur = cur.setdefault(p, {})
    last = parts[-1]
    if isinstance(cur, list):
        cur[int(last)] = value
    else:
        cur[last] = value


def parse_value(text: str):
    """A ``--set`` value, read as a TOML value (numbers, lists, strings, booleans)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict, overrides: list[str] | None):
    """Applies ``--set key=value`` overrides to a parsed case or study, in order."""
    for ov in overrides or []:
        if "=" not in ov:
            raise CaseError(f"invalid --set {ov!r}: expected key=value")
        k, v = ov.split("=", 1)
        try:
            set_dotted(data, k.strip(), parse_value(v.strip()))
        except (IndexError, ValueError, TypeError, AttributeError) as e:
            raise CaseError(f"invalid --set {ov!r}: {e}") from None


def load_case(source: str | Path | dict, overrides: list[str] | None = None, model=None):
    """Reads, overrides and validates a case. The schema is ``model``, or chosen by the
    case's ``kind``: "field" (default, :class:`FieldCase`), "powder"
    (:class:`ferrox.powdercase.PowderCase`) or "fluid" (:class:`ferrox.fluidcase.FluidCase`)."""
    if isinstance(source, dict):
        data, name = dict(source), "case"
    else:
        path = Path(source)
        if not path.exists():
            raise CaseError(f"case file not found: {path}")
        if not path.is_file():
            raise CaseError(f"invalid case file {path}: not a file")
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as e:
            raise CaseError(f"{path}: not valid TOML: {e}") from None
        except UnicodeDecodeError as e:
            raise CaseError(f"{path}: not a text (UTF-8) case file: {e}") from None
        except OSError as e:
            raise CaseError(f"{path}: cannot be read: {e.strerror or e}") from None
        name = str(path)
    apply_overrides(data, overrides)
    if not isinstance(source, dict):
        data.setdefault("base_dir", str(Path(source).resolve().parent))
    if model is None:
        kind = data.get("kind", "field")
        if kind == "powder":
            from .powdercase import PowderCase as model
        elif kind == "fluid":
            from .fluidcase import FluidCase as model
        elif kind == "field":
            model = FieldCase
        else:
            raise CaseError(f"{name}: invalid kind = {kind!r}: expected 'field', 'powder' or 'fluid'")
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise CaseError(_format(e, name)) from None
