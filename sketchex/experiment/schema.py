"""The experiment file: a TOML document validated by Pydantic (unknown keys are errors).

Paths inside the file are relative to the file. ``load_experiment`` returns a frozen
:class:`Experiment`; every error is a :class:`ConfigError` with one line naming the file and key.
"""

from __future__ import annotations

import dataclasses
import enum
import inspect
import logging
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Literal, Optional

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PrivateAttr,
    Tag,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from ..camera import Camera, CameraError
from ..deform import deform
from ..example.options import Options
from ..mesh.primitives import PRIMITIVES
from ..sim.params import SOLVER_ONLY, Params
from ..sim.scene import select
from .svg_stroke import SVG_SPACING_PX, SvgStrokeError, svg_stroke

log = logging.getLogger(__name__)


class ConfigError(ValueError):
    """A bad experiment file, with a one-line message."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)  # NaN or infinity anywhere is a mistake


Vec3 = tuple[float, float, float]

PRIMITIVE_KEYS = {name: set(inspect.signature(make).parameters) for name, make in PRIMITIVES.items()}  # each primitive's parameters, from its signature
CAMERA_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Camera) if f.default is not dataclasses.MISSING}


class MeshSpec(_Model):
    """The rest mesh: a file meshio reads (``path``) or a built-in ``primitive``."""

    path: Optional[str] = Field(None, description="tetrahedral mesh file, or a closed triangle surface (.obj .stl .off .ply) to tetrahedralize; relative to the experiment file")
    edge_length: Optional[float] = Field(None, gt=0, le=0.5, description="surface files: the tets' ideal edge length over the bounding-box diagonal (fTetWild; default 0.05)")
    primitive: Optional[Literal[tuple(PRIMITIVES)]] = Field(None, description="built-in mesh")
    resolution: Optional[int] = Field(None, ge=1, le=40, description="sphere/peanut: number of point shells (1 = the paper's ~220-tet sphere); creature: lattice cubes across (>= 8)")
    radius: Optional[float] = Field(None, gt=0)
    waist: Optional[float] = Field(None, ge=0, lt=1)
    size: Optional[Vec3] = None
    cells: Optional[tuple[int, int, int]] = None
    major: Optional[float] = Field(None, gt=0)
    minor: Optional[float] = Field(None, gt=0)
    segments: Optional[int] = Field(None, ge=3)
    cross: Optional[int] = Field(None, ge=1)

    @model_validator(mode="after")
    def _one_source(self):
        if (self.path is None) == (self.primitive is None):
            raise ValueError("give exactly one of 'path' or 'primitive'")
        given = {k for k in self.model_fields_set if k not in ("path", "primitive") and not (k == "edge_length" and self.path is not None)}
        allowed = PRIMITIVE_KEYS.get(self.primitive, set())
        extra = given - allowed
        if extra:
            what = f"primitive {self.primitive!r}" if self.primitive else "a mesh file"
            raise ValueError(f"{', '.join(sorted(extra))} not a parameter of {what}")
        return self

    def primitive_kwargs(self) -> dict:
        return {k: getattr(self, k) for k in PRIMITIVE_KEYS.get(self.primitive, ()) if getattr(self, k) is not None}


class ViewSpec(_Model):
    """A named camera (METHOD.md section 3 conventions)."""

    name: str
    eye: Vec3
    target: Vec3 = (0.0, 0.0, 0.0)
    up: Vec3 = CAMERA_DEFAULTS["up"]
    projection: Literal["perspective", "orthographic"] = CAMERA_DEFAULTS["projection"]
    fov_y_deg: Optional[float] = Field(None, description="perspective only")
    ortho_height: Optional[float] = Field(None, description="orthographic only: world units spanned by the image height")
    width: int = CAMERA_DEFAULTS["width"]
    height: int = CAMERA_DEFAULTS["height"]

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return _checked_name(v, "view")

    @model_validator(mode="after")
    def _projection_keys(self):
        if self.projection == "perspective" and self.ortho_height is not None:
            raise ValueError("ortho_height is for orthographic views")
        if self.projection == "orthographic" and self.fov_y_deg is not None:
            raise ValueError("fov_y_deg is for perspective views")
        try:
            self.camera()
        except CameraError as exc:
            raise ValueError(str(exc)) from None
        return self

    def camera(self) -> Camera:
        kw = dict(eye=self.eye, target=self.target, up=self.up, projection=self.projection, width=self.width, height=self.height)
        if self.fov_y_deg is not None:
            kw["fov_y_deg"] = self.fov_y_deg
        if self.ortho_height is not None:
            kw["ortho_height"] = self.ortho_height
        return Camera(**kw)


class StrokeSpec(_Model):
    """A closed outline in pixel coordinates of one view (origin top-left, y down): its
    ``points``, or a path or polygon of an SVG file (``svg``, ``element`` its id, curves sampled
    every ``spacing_px``), read into ``points`` when the experiment is loaded."""

    name: str
    view: str
    points: list[tuple[float, float]] = Field(description="pixels, origin top-left, y down (filled from svg when that is given)")
    svg: Optional[str] = Field(None, description="an SVG file (relative to the experiment) holding the stroke as a path or polygon")
    element: Optional[str] = Field(None, description="svg: the id of the path or polygon (omit when the file has only one)")
    spacing_px: float = Field(SVG_SPACING_PX, gt=0, description="svg: curves are sampled every this many pixels")

    @model_validator(mode="after")
    def _svg_keys(self):
        if self.svg is None and (self.element is not None or "spacing_px" in self.model_fields_set):
            raise ValueError("element and spacing_px are for a stroke read from an svg file")
        return self

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return _checked_name(v, "stroke")


NAME_CHARS = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
NAME_MAX = 64  # characters: a name is a file name (examples/<name>.vtu) and a Rerun entity path


def _checked_name(v: str, kind: str) -> str:
    """``v`` if it is a safe name: it names files, Rerun entities and text on the drawing page."""
    if not NAME_CHARS.fullmatch(v) or len(v) > NAME_MAX:
        shown = v if len(v) <= NAME_MAX else v[:NAME_MAX] + "..."
        raise ValueError(f"{kind} name {shown!r} must be letters, digits, '_', '-' and '.', not starting with '.' or '-', at most {NAME_MAX} characters")
    return v


class MultiViewSpec(_Model):
    """One example from strokes in several views (``example.post.multiview``): its silhouette in
    each of those views matches that view's stroke."""

    name: str = Field(description="the example's name (for simulation.examples, simulation.start and the outputs)")
    strokes: list[str] = Field(description="strokes, one per view, that the example's silhouettes match")

    @field_validator("strokes")
    @classmethod
    def _some(cls, v):
        if not v:
            raise ValueError("name at least one stroke (one per view)")
        return v

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return _checked_name(v, "example")


def _fields_of(cls) -> dict:
    """Pydantic field definitions from a parameter dataclass's fields (type, default, bounds,
    description: each written once, in the dataclass)."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        md = dict(f.metadata)
        description = md.pop("description", "") or None
        out[f.name] = (hints[f.name], Field(f.default, description=description, **md))
    return out


class _PipelineTable(_Model):
    def options(self) -> Options:
        return Options(**self.model_dump())


PipelineSpec = create_model("PipelineSpec", __base__=_PipelineTable, __doc__="Example generation parameters (defaults: the improved method); from ``example.options.Options``.",
                            **_fields_of(Options))


class DeformationSpec(_Model):
    """An example shape made by a named deformation of the rest mesh (``sketchex.deform``)."""

    name: str = Field(description="the example's name (for simulation.start and the recording)")
    deformation: Literal["bend", "twist", "shear", "taper", "scale"]
    axis: Literal["x", "y", "z"] = Field("y", description="the axis it runs along (bend, twist, shear, taper)")
    direction: Literal["x", "y", "z"] = Field("x", description="bend: the side it curves toward; shear: the direction points move")
    angle_deg: Optional[float] = Field(None, ge=-360, le=360, description="bend: the arc's angle; twist: the turn from one end to the other")
    strain: Optional[float] = Field(None, ge=-5, le=5, description="shear: displacement per unit length along the axis")
    taper: Optional[float] = Field(None, gt=-1, lt=1, description="taper: the ends' cross-sections scale by 1 - taper and 1 + taper")
    factor: Optional[Vec3] = Field(None, description="scale: the factor per axis")

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return _checked_name(v, "example")

    @model_validator(mode="after")
    def _params(self):
        need = {"bend": "angle_deg", "twist": "angle_deg", "shear": "strain", "taper": "taper", "scale": "factor"}[self.deformation]
        given = {k for k in ("angle_deg", "strain", "taper", "factor") if getattr(self, k) is not None}
        if need not in given:
            raise ValueError(f"deformation {self.deformation!r} needs {need!r}")
        if given - {need}:
            raise ValueError(f"{', '.join(sorted(given - {need}))} not a parameter of deformation {self.deformation!r}")
        uses_direction = self.deformation in ("bend", "shear")
        if uses_direction and self.direction == self.axis:
            raise ValueError(f"direction must differ from axis ({self.axis!r})")
        if self.factor is not None and min(self.factor) <= 0:
            raise ValueError(f"factor must be positive, got {self.factor}")
        return self

    def shape(self, V):
        """The deformed rest positions."""

        kw = {"bend": dict(axis=self.axis, direction=self.direction, angle_deg=self.angle_deg), "twist": dict(axis=self.axis, angle_deg=self.angle_deg),
              "shear": dict(axis=self.axis, direction=self.direction, strain=self.strain), "taper": dict(axis=self.axis, taper=self.taper),
              "scale": dict(factor=self.factor)}[self.deformation]
        return deform(V, self.deformation, **kw)


class Source(enum.Enum):
    """Where a simulation example named by a string comes from (a file path is the other case)."""

    STROKE = "stroke"  # a stroke's single-view example
    VIEWS = "views"  # a multi-view example ([[examples]])


# a simulation example: a stroke name or file (a string) or an analytic deformation (a table)
EXAMPLE_TAGS = ("example name or file", "example table")
ExampleItem = typing.Annotated[
    typing.Union[typing.Annotated[str, Tag(EXAMPLE_TAGS[0])], typing.Annotated[DeformationSpec, Tag(EXAMPLE_TAGS[1])]],
    Discriminator(lambda v: EXAMPLE_TAGS[0] if isinstance(v, str) else EXAMPLE_TAGS[1]),
]


def _nonzero_normal(v):
    big = max(abs(x) for x in v)
    if not big > 0 or not sum((x / big) ** 2 for x in v) > 0:
        raise ValueError("a plane's normal must not be zero")
    return v


class PlaneSpec(_Model):
    """A collision plane: the body stays on the side its normal points to."""

    point: Vec3
    normal: Vec3
    friction: float = Field(Params.friction, ge=0, le=1, description="fraction of tangential velocity lost on contact")
    restitution: float = Field(Params.restitution, ge=0, le=1, description="bounce: fraction of normal velocity kept")

    @field_validator("normal")
    @classmethod
    def _nonzero(cls, v):
        return _nonzero_normal(v)


class ColliderSpec(_Model):
    """An obstacle or a wall (``sim.colliders``): the body stays outside a sphere or a box, on
    the side a plane's normal points to. The fem solver takes every shape; shape matching
    takes planes (``simulation.planes``)."""

    shape: Literal["plane", "sphere", "box"]
    point: Optional[Vec3] = Field(None, description="plane: a point on it")
    normal: Optional[Vec3] = Field(None, description="plane: the side the body stays on")
    centre: Optional[Vec3] = Field(None, description="sphere, box: the centre")
    radius: Optional[float] = Field(None, gt=0, description="sphere: the radius")
    size: Optional[Vec3] = Field(None, description="box: the edge lengths along x, y, z (axis-aligned)")
    friction: float = Field(Params.friction, ge=0, le=1, description="fem: the Coulomb coefficient")
    restitution: float = Field(Params.restitution, ge=0, le=1, description="bounce: fraction of normal velocity kept at an impact")

    @model_validator(mode="after")
    def _params(self):
        need = {"plane": ("point", "normal"), "sphere": ("centre", "radius"), "box": ("centre", "size")}[self.shape]
        given = {k for k in ("point", "normal", "centre", "radius", "size") if getattr(self, k) is not None}
        missing = [k for k in need if k not in given]
        if missing:
            raise ValueError(f"a {self.shape} needs {missing[0]!r}")
        if given - set(need):
            raise ValueError(f"{sorted(given - set(need))[0]!r} is not a parameter of a {self.shape}")
        if self.shape == "plane":
            _nonzero_normal(self.normal)
        if self.shape == "box" and not min(self.size) > 0:
            raise ValueError(f"a box's size must be > 0 along every axis, got {list(self.size)}")
        return self

    def row(self) -> tuple:
        """The collider table's row (``sim.colliders.make_colliders``)."""
        params = {"plane": (self.point, self.normal), "sphere": (self.centre, self.radius), "box": (self.centre, tuple(0.5 * x for x in self.size or (0, 0, 0)))}[self.shape]
        return (self.shape, params, self.friction, self.restitution)


class HalfSpace(_Model):
    point: Vec3
    normal: Vec3

    @field_validator("normal")
    @classmethod
    def _nonzero(cls, v):
        return _nonzero_normal(v)


class SelectionSpec(_Model):
    """Vertices of the rest mesh: in a box, behind a plane (the side its normal points away
    from), or listed; the union of those given."""

    box: Optional[tuple[Vec3, Vec3]] = Field(None, description="[[x0, y0, z0], [x1, y1, z1]]: the vertices inside")
    plane: Optional[HalfSpace] = Field(None, description="{point, normal}: the vertices on the side the normal points away from")
    vertices: Optional[list[int]] = Field(None, description="vertex indices")

    @model_validator(mode="after")
    def _some(self):
        if self.box is None and self.plane is None and self.vertices is None:
            raise ValueError("give box, plane or vertices")
        return self

    def select(self, V):
        return select(V, self.box, None if self.plane is None else (self.plane.point, self.plane.normal), self.vertices)


class HandleSpec(SelectionSpec):
    """Vertices moved along a keyframed path (offsets from where they start), as if dragged."""

    keyframes: list[tuple[float, Vec3]] = Field(min_length=1, description="[[t seconds, [dx, dy, dz]], ...]: from [0, [0, 0, 0]] (where the vertices start), times increasing; linear in between, held after the last")

    @field_validator("keyframes")
    @classmethod
    def _a_path(cls, v):
        t0, o0 = v[0]
        if t0 != 0 or any(o0):
            raise ValueError("the path starts where the vertices are: the first keyframe must be [0.0, [0.0, 0.0, 0.0]]")
        if any(b[0] <= a[0] for a, b in zip(v, v[1:])):
            raise ValueError("keyframe times must increase")
        return v


class _SimulationTable(_Model):
    """What a run does with the simulation (the physics: ``sim.params.Params``)."""

    steps: int = Field(1500, ge=1, description="time steps")
    examples: Optional[list[ExampleItem]] = Field(
        None, description="stroke names, example mesh files (.node or any meshio mesh) or analytic deformations of the rest mesh ({name, deformation, ...}); default: every stroke")
    start: str = Field("rest", description="'rest' or the name of an example (a stroke, or a file's stem)")
    offset: Vec3 = Field((0.0, 0.0, 0.0), description="translation applied to the start shape")
    initial_velocity: Vec3 = Field((0.0, 0.0, 0.0), description="initial velocity of every vertex")
    initial_angular_velocity: Vec3 = Field((0.0, 0.0, 0.0), description="initial spin (rad/s) about the start shape's centre of mass")
    planes: list[PlaneSpec] = Field(default_factory=list, description="collision planes at any orientation (beside floor_height)")
    colliders: list[ColliderSpec] = Field(default_factory=list, description="obstacles and walls: spheres, boxes, planes (fem; shape matching takes planes only)")
    pins: list[SelectionSpec] = Field(default_factory=list, description="vertices held where they start")
    handles: list[HandleSpec] = Field(default_factory=list, description="vertices moved along keyframed paths")
    record_every: int = Field(5, ge=1, description="record a frame every this many steps")
    stop_at_rest: Optional[float] = Field(None, gt=0, description="stop early once every speed is below this (m/s)")

    @model_validator(mode="before")
    @classmethod
    def _classic_file(cls, data):
        """A table that sets shape matching's stiffness (``alpha``, ...) and names no solver
        is an experiment written for it: it keeps running it (with a note: ``experiment_from_dict``)."""
        if isinstance(data, dict) and "solver" not in data:
            if any(k in data for k in SOLVER_ONLY["shape_matching"]):
                data = {**data, "solver": "shape_matching"}
        return data

    @model_validator(mode="after")
    def _solver_settings(self):
        other = "shape_matching" if self.solver == "fem" else "fem"
        given = [k for k in SOLVER_ONLY[other] if k in self.model_fields_set]
        if given:
            raise ValueError(f"{given[0]} is a {other} setting, and the solver is {self.solver!r} (set solver = {other!r} to use it)")
        if self.solver == "shape_matching":
            for i, c in enumerate(self.colliders):
                if c.shape != "plane":
                    raise ValueError(f"colliders[{i}]: a {c.shape} needs the fem solver (shape_matching collides with planes only)")
        return self

    def params(self) -> Params:
        return Params(**{f.name: getattr(self, f.name) for f in dataclasses.fields(Params)})


SimulationSpec = create_model("SimulationSpec", __base__=_SimulationTable,
                              __doc__="The example-based simulation (Koyama et al. 2012's examples; solver fem, or shape_matching). Omit the table to skip the simulation.", **_fields_of(Params))


class Experiment(_Model):
    """An experiment: a mesh, named views, strokes drawn in them, and parameters."""

    name: str = "experiment"
    mesh: MeshSpec
    views: list[ViewSpec] = Field(default_factory=list, description="the cameras strokes are drawn in (a simulation-only experiment needs none)")
    strokes: list[StrokeSpec] = Field(default_factory=list)
    examples: list[MultiViewSpec] = Field(default_factory=list, description="examples from strokes in several views; a stroke named here is still made (and written) as its own view's example, but the simulation uses it only if simulation.examples names it")
    pipeline: PipelineSpec = PipelineSpec()
    simulation: Optional[SimulationSpec] = None
    _base_dir: str = PrivateAttr(".")  # folder relative paths are resolved against
    _source: str = PrivateAttr("experiment")  # the file it came from, for messages

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return _checked_name(v, "experiment")

    @model_validator(mode="after")
    def _names(self):
        for kind, items in (("view", self.views), ("stroke", self.strokes)):
            seen = set()
            for it in items:
                if it.name in seen:
                    raise ValueError(f"duplicate {kind} name {it.name!r}")
                seen.add(it.name)
        views = {v.name for v in self.views}
        for i, s in enumerate(self.strokes):
            if s.view not in views:
                raise ValueError(f"strokes[{i}] ({s.name!r}) names view {s.view!r}, not one of {sorted(views)}")
        strokes = {s.name: s for s in self.strokes}
        seen = set()
        for i, e in enumerate(self.examples):
            where = f"examples[{i}] ({e.name!r})"
            if e.name in seen or e.name in strokes:
                raise ValueError(f"{where}: the name is already {'a stroke' if e.name in strokes else 'another example'}'s")
            seen.add(e.name)
            missing = [n for n in e.strokes if n not in strokes]
            if missing:
                raise ValueError(f"{where}: no stroke named {missing[0]!r} (strokes: {sorted(strokes)})")
            if len(set(e.strokes)) < len(e.strokes):
                raise ValueError(f"{where}: a stroke is listed twice ({sorted(n for n in e.strokes if e.strokes.count(n) > 1)[0]!r})")
            in_view: dict = {}
            for n in e.strokes:
                v = strokes[n].view
                if v in in_view:
                    raise ValueError(f"{where}: strokes {in_view[v]!r} and {n!r} are both in view {v!r}; give one stroke per view")
                in_view[v] = n
        if self.simulation is not None:
            sim = self.simulation
            names = self.example_names()
            if len(set(names)) != len(names):
                raise ValueError(f"simulation.examples: names repeat: {names}")
            if sim.start != "rest" and sim.start not in names:
                raise ValueError(f"simulation.start: {sim.start!r} is not 'rest' nor one of the examples {names}")
        return self

    def example_sources(self) -> list[tuple[str, typing.Union[str, DeformationSpec]]]:
        """``(name, source)`` of each simulation example: source ``Source.STROKE``, ``Source.VIEWS``, a file path or a
        :class:`DeformationSpec`."""
        if self.simulation is None:
            return []
        strokes = {s.name for s in self.strokes}
        multi = {e.name for e in self.examples}
        items = self.simulation.examples if self.simulation.examples is not None else self.default_examples()
        return [(it.name, it) if isinstance(it, DeformationSpec) else (it, Source.STROKE) if it in strokes else (it, Source.VIEWS) if it in multi else (Path(it).stem, it)
                for it in items]

    def default_examples(self) -> list[str]:
        """The examples a run makes: every multi-view example, and every stroke no multi-view example uses."""
        used = {n for e in self.examples for n in e.strokes}
        return [e.name for e in self.examples] + [s.name for s in self.strokes if s.name not in used]

    def example_names(self) -> list[str]:
        return [n for n, _ in self.example_sources()]

    @property
    def source(self) -> str:
        """The file the experiment was read from (or what made it), for messages."""
        return self._source

    def resolve(self, rel: str) -> Path:
        p = Path(rel)
        return p if p.is_absolute() else Path(self._base_dir) / p

    def view(self, name: str) -> ViewSpec:
        return next(v for v in self.views if v.name == name)


PAPER_EXPERIMENT_FILE = Path(__file__).with_name("paper_sphere_triangle.toml")  # experiments/paper_sphere_triangle.toml, shipped in the package


def paper_experiment_data() -> dict:
    """The paper's experiment (``sketchex run`` with no file), as the data of its TOML file."""
    return read_toml(PAPER_EXPERIMENT_FILE)


WORDS = {2: "two", 3: "three", 4: "four"}
SHAPE_ERRORS = {"tuple_type", "list_type", "too_short", "too_long", "missing", "int_type", "int_parsing", "int_from_float", "float_type", "float_parsing"}  # pydantic's: a list of the wrong shape


def _unwrap(t):
    """``t`` without ``Optional``."""
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(t) if a is not type(None)]
        return args[0] if len(args) == 1 else None
    return t


def _tuple_hint(t) -> str | None:
    """What a fixed-length tuple of numbers expects (``three integers, like [4, 4, 4]``)."""
    args = typing.get_args(t)
    if typing.get_origin(t) is not tuple or not args or Ellipsis in args or not set(args) <= {int, float}:
        return None
    n, word = len(args), "integers" if all(a is int for a in args) else "numbers"
    like = [4] * n if word == "integers" else [0.0] * (n - 1) + [1.0]
    return f"expected {WORDS.get(n, n)} {word}, like {like}"


def _fixed_tuple(loc: tuple) -> tuple[int, str] | None:
    """Where ``loc`` is in (or at) a fixed-length tuple of numbers of the schema: how many of
    ``loc``'s parts lead to it, and what it expects."""
    t = Experiment
    for k in range(len(loc) + 1):
        t = _unwrap(t)
        hint = _tuple_hint(t)
        if hint is not None:
            return k, hint
        if k == len(loc) or t is None:
            return None
        part = loc[k]
        if isinstance(part, int) and typing.get_origin(t) is list:
            t = typing.get_args(t)[0]
        elif isinstance(t, type) and issubclass(t, BaseModel) and part in t.model_fields:
            t = t.model_fields[part].annotation
        else:
            return None
    return None


def _format(exc: ValidationError, where: str) -> str:
    err = exc.errors()[0]
    parts, msg = err["loc"], err["msg"].removeprefix("Value error, ")
    fixed = _fixed_tuple(tuple(parts)) if err["type"] in SHAPE_ERRORS else None
    if fixed is not None:  # a wrong length, a non-list or a non-number inside: say what it takes
        parts, msg = parts[:fixed[0]], fixed[1]
    loc = ""
    for part in parts:
        if part in EXAMPLE_TAGS:
            continue  # which kind of example it was read as: not a key of the file
        loc += f"[{part}]" if isinstance(part, int) else (f".{part}" if loc else str(part))
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    more = f" (and {len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 and fixed is None else ""
    return f"{where}: {loc + ': ' if loc else ''}{msg}{more}"


def _strokes_from_svg(data: dict, where: str, base_dir) -> dict:
    """``data`` with the points of every stroke given by an svg file read from it."""
    strokes = data.get("strokes")
    if not isinstance(strokes, list) or not any(isinstance(s, dict) and "svg" in s for s in strokes):
        return data

    out = []
    for i, s in enumerate(strokes):
        if isinstance(s, dict) and s.get("svg") is not None:
            label = f"{where}: strokes[{i}]" + (f" ({s['name']!r})" if "name" in s else "")
            if "points" in s:
                raise ConfigError(f"{label}: give points or svg, not both")
            if not isinstance(s["svg"], str) or not isinstance(s.get("element", ""), str) or not isinstance(s.get("spacing_px", SVG_SPACING_PX), (int, float)) or not s.get("spacing_px", SVG_SPACING_PX) > 0:
                raise ConfigError(f"{label}: svg and element must be strings, spacing_px a positive number")
            p = Path(s["svg"])
            try:
                pts = svg_stroke(p if p.is_absolute() else Path(base_dir) / p, s.get("element"), float(s.get("spacing_px", SVG_SPACING_PX)))
            except SvgStrokeError as exc:
                raise ConfigError(f"{label}: {exc}") from None
            s = {**s, "points": pts.tolist()}
        out.append(s)
    return {**data, "strokes": out}


def experiment_from_dict(data: dict, where: str = "experiment", base_dir: str | Path = ".") -> Experiment:
    data = _strokes_from_svg(data, where, base_dir)
    try:
        exp = Experiment.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format(exc, where)) from None
    exp._base_dir = str(base_dir)
    exp._source = where
    table = data.get("simulation")
    if isinstance(table, dict) and "solver" not in table and exp.simulation.solver == "shape_matching":
        key = next(k for k in SOLVER_ONLY["shape_matching"] if k in table)
        log.warning(f"{where}: simulation.{key} is a shape_matching setting and no simulation.solver is given: running shape_matching, Koyama's clusters, as "
                    "this file was written for (set solver = \"shape_matching\" to silence this, or give the fem solver's youngs_modulus instead)")
    return exp


def read_toml(path, what: str = "experiment") -> dict:
    """A TOML file's data, or a one-line ConfigError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: {what} file not found")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def load_experiment(path) -> Experiment:
    """Read and validate an experiment TOML file."""
    path = Path(path)
    return experiment_from_dict(read_toml(path), str(path), path.parent.resolve())
