"""The objects of the synthetic benchmark (SPEC §6): meshes, colours, masses, BOP model files.

Two sources of objects, one container (:class:`SynthObject`):

- :func:`default_object_set`: seven tabletop objects, five from the meshes that ship inside
  ``pybullet_data`` (duck, mug, jenga brick, bunny, a shape-sorter toy) and two procedural
  solids of revolution (a can and a ring), because ``pybullet_data`` has no finely tessellated
  one (its torus is a coarse, irregular 47-gon). Ids 1-4 are the objects of the reference
  ``shared/reference/bop_mini`` (can, duck, mug, brick) at the same sizes; the duck and the
  mug are the very same geometry. Left out: the teddy (15 touching convex hulls, a third of
  whose surface lies inside the solid) and the lego brick (38 loose parts, doubled faces).
- :func:`load_object_folder`: a user folder of PLY/OBJ meshes in a stated unit.

Every model is in metres, in its own model frame, which is the frame of the PLY that
:func:`write_bop_models` writes (``obj_XXXXXX.ply`` in mm + ``models_info.json``). Default
objects are z-up, centred on their bounding-box centre, longest side 5-25 cm. Faces are
counter-clockwise seen from outside, as the renderer (which culls back faces) requires.
Vertices are rounded to what a float32 PLY in mm holds, so the written file is exactly the model.

Symmetries are BOP's (``uni6d.models3d``): discrete ``[R | t]`` with t in m, continuous
``{"axis", "offset" m}``, and they hold for shape *and* colour.
"""

from __future__ import annotations

import functools
import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from uni6d.conventions import M_PER_MM, MM_PER_M
from uni6d.files import atomic_write
from uni6d.geometry.checks import check_int
from uni6d.models3d import ObjectModel, load_mesh, mesh_unit_scale, scale_symmetries

__all__ = [
    "SynthObject",
    "DEFAULT_OBJECT_NAMES",
    "SYMMETRIES_FILE",
    "default_object_set",
    "load_object_folder",
    "write_bop_models",
]

DEFAULT_OBJECT_NAMES: tuple[str, ...] = ("can", "duck", "mug", "brick", "bunny", "ring", "wedge")

# Optional file in a user object folder: {file stem: {"symmetries_discrete": [...],
# "symmetries_continuous": [...]}} in the folder's unit.
SYMMETRIES_FILE = "symmetries.json"

_MESH_SUFFIXES = (".ply", ".obj")
_SYMMETRY_KEYS = ("symmetries_discrete", "symmetries_continuous")

# Source meshes in pybullet_data are y-up; +90 deg about x maps +y to +z (the reference duck).
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

# Flat faces are split to this edge length: BOP's MSSD/MSPD are evaluated at model vertices.
_MAX_FLAT_EDGE_M = 0.010

# Colours of user meshes that carry none (distinct hues, cycled by obj_id).
_PALETTE: tuple[tuple[int, int, int], ...] = (
    (217, 191, 51),
    (230, 51, 51),
    (76, 128, 230),
    (60, 170, 90),
    (150, 100, 200),
    (240, 140, 40),
    (60, 190, 200),
    (200, 90, 150),
)


# --------------------------------------------------------------------------------------------
# Container
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class SynthObject:
    """One object of the synthetic generator: model, appearance and mass.

    Arrays are read-only (objects are shared by every scene).

    Attributes:
        obj_id: Dataset object id (>= 1), equal to ``model.obj_id``.
        name: Short name (``"duck"``; a user mesh: its file stem).
        model: Geometry in metres, model frame = the frame of the written PLY; has faces.
        vertex_colors: (N, 3) uint8 RGB, one per ``model.vertices`` row.
        texture_path: Colour image of a textured mesh, or None.
        uv: (N, 2) float64 texture coordinates of the vertices (OBJ convention: v up from the
            image's bottom row), or None; given exactly when ``texture_path`` is.
        mass_kg: Mass for the physics engine (volume x density), kg.
        source: Where the mesh came from (file, or "procedural").
    """

    obj_id: int
    name: str
    model: ObjectModel
    vertex_colors: np.ndarray
    texture_path: Path | None = None
    uv: np.ndarray | None = None
    mass_kg: float
    source: str

    def __post_init__(self) -> None:
        if not isinstance(self.model, ObjectModel):
            raise TypeError(f"model must be a uni6d.models3d.ObjectModel, got {type(self.model).__name__}")
        check_int(self.obj_id, "obj_id", 1)
        if int(self.obj_id) != self.model.obj_id:
            raise ValueError(f"obj_id {self.obj_id} differs from model.obj_id {self.model.obj_id}")
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty str, got {self.name!r}")
        if self.model.faces is None or len(self.model.faces) == 0:
            raise ValueError(f"object {self.name!r}: model must be a triangle mesh (faces), got a point cloud")
        n = len(self.model.vertices)
        colors = np.asarray(self.vertex_colors)
        if colors.dtype != np.uint8:
            raise TypeError(f"vertex_colors must be uint8 RGB, got {colors.dtype}")
        if colors.shape != (n, 3):
            raise ValueError(f"vertex_colors must have shape ({n}, 3) (one RGB per vertex), got {colors.shape}")
        texture = None if self.texture_path is None else Path(self.texture_path)
        uv = None
        if self.uv is not None:
            uv = np.asarray(self.uv, dtype=np.float64)
            if uv.shape != (n, 2) or not np.all(np.isfinite(uv)):
                raise ValueError(f"uv must be ({n}, 2) finite texture coordinates, got shape {uv.shape}")
        if (texture is None) != (uv is None):
            raise ValueError(
                f"texture_path and uv go together, got texture_path={texture} and "
                f"uv {'None' if uv is None else 'given'}"
            )
        if texture is not None and not texture.is_file():
            raise FileNotFoundError(f"texture of object {self.name!r} not found: {texture}")
        mass = float(self.mass_kg)
        if not (math.isfinite(mass) and mass > 0):
            raise ValueError(f"mass_kg must be a finite mass > 0 in kg, got {self.mass_kg!r}")
        if not isinstance(self.source, str):
            raise TypeError(f"source must be a str, got {type(self.source).__name__}")
        for key, value in {
            "obj_id": int(self.obj_id),
            "vertex_colors": _read_only(colors),
            "texture_path": texture,
            "uv": None if uv is None else _read_only(uv),
            "mass_kg": mass,
        }.items():
            object.__setattr__(self, key, value)


@dataclass
class _Mesh:
    """A mesh being built: metres, before it becomes a SynthObject."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    uv: np.ndarray | None = None
    texture_path: Path | None = None
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)
    symmetries_continuous: list[dict[str, Any]] = field(default_factory=list)


# --------------------------------------------------------------------------------------------
# Default set
# --------------------------------------------------------------------------------------------
def default_object_set() -> list[SynthObject]:
    """The seven default objects, ids 1..7 in :data:`DEFAULT_OBJECT_NAMES` order.

    ====  =====  ===================================  =================  =====================
    id    name   source                               size (mm)          symmetry
    ====  =====  ===================================  =================  =====================
    1     can    procedural cylinder, 40 sections     70 x 70 x 100      continuous about z
    2     duck   pybullet_data/duck.obj, textured     90 x 62.7 x 83.8   none
    3     mug    pybullet_data/objects/mug.obj        82 x 121.6 x 100   none
    4     brick  pybullet_data/jenga/jenga.obj        50 x 75 x 40       180 deg about x, y, z
    5     bunny  pybullet_data/bunny.obj              56.3 x 120 x 87.7  none
    6     ring   procedural torus, 64 x 24 sections   110 x 110 x 30     continuous z + flip x
    7     wedge  pybullet_data/toys/prism.obj         84.3 x 118 x 64.3  180 deg about z
    ====  =====  ===================================  =================  =====================

    The can's top band and lid are silver and the rest gold, so it is not symmetric under a
    flip (its shape is); the ring's colour is uniform, so it is. Deterministic; built once per
    process (the objects are immutable, so the list shares them).
    """
    return list(_default_objects())


@functools.lru_cache(maxsize=1)
def _default_objects() -> tuple[SynthObject, ...]:
    builders = {
        "can": (_build_can, 900.0),  # a full 330 ml drink can: ~350 g
        "duck": (_build_duck, 300.0),  # hollow rubber toy
        "mug": (_build_mug, 1600.0),  # ceramic walls: ~360 g
        "brick": (_build_brick, 600.0),  # wood
        "bunny": (_build_bunny, 1000.0),  # solid plastic figurine
        "ring": (_build_ring, 1100.0),  # rubber
        "wedge": (_build_wedge, 700.0),  # wooden toy
    }
    objects = []
    for obj_id, name in enumerate(DEFAULT_OBJECT_NAMES, start=1):
        build, density = builders[name]
        mesh, source = build()
        objects.append(_make_object(obj_id, name, mesh, density, source))
    return tuple(objects)


def _build_can() -> tuple[_Mesh, str]:
    gold, silver = (217, 191, 51), (200, 200, 205)
    mesh = _revolved_can(
        radius=0.035,
        height=0.100,
        sections=40,
        bands=((-0.050, 0.030, gold), (0.030, 0.050, silver)),
        bottom_rgb=gold,
        top_rgb=silver,
    )
    # Colours depend on height only: every rotation about z maps the can onto itself, a flip does not.
    mesh.symmetries_continuous = [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}]
    return mesh, "procedural: cylinder r 35 mm, h 100 mm, 40 sections (as bop_mini obj 1)"


def _build_duck() -> tuple[_Mesh, str]:
    path = _pybullet_file("duck.obj")
    vertices, faces = load_mesh(path, unit="m")  # the file's unit does not matter: rescaled below
    colors, uv, texture = _read_appearance(path, len(vertices))
    if texture is None:
        raise ValueError(f"{path}: expected a textured mesh (duckCM.png), trimesh found no texture")
    vertices = _fit_tabletop(vertices @ _Y_UP_TO_Z_UP.T, longest_m=0.090)
    # The seams' split vertices are kept: each carries its own uv.
    return _Mesh(vertices, faces, colors, uv=uv, texture_path=texture), "pybullet_data/duck.obj"


def _build_mug() -> tuple[_Mesh, str]:
    path = _pybullet_file("objects/mug.obj")
    vertices, faces = load_mesh(path, unit="m")  # already metres and z-up
    vertices = vertices - _bbox_centre(vertices)
    return _Mesh(vertices, faces, _uniform(len(vertices), (230, 51, 51))), "pybullet_data/objects/mug.obj"


def _build_brick() -> tuple[_Mesh, str]:
    path = _pybullet_file("jenga/jenga.obj")
    vertices, faces = load_mesh(path, unit="m")  # a unit cube, split per uv
    vertices, faces = _merge_duplicate_vertices(vertices, faces)
    vertices = _fit_tabletop(vertices, size_m=(0.050, 0.075, 0.040))
    vertices, faces = _subdivide_to_edge(vertices, faces, _MAX_FLAT_EDGE_M)
    # Uniform colour (not the wood texture, which would break the symmetry): a box with three
    # different sides is symmetric under the three 180 deg rotations about its axes.
    mesh = _Mesh(vertices, faces, _uniform(len(vertices), (76, 128, 230)))
    mesh.symmetries_discrete = [
        np.diag([1.0, -1.0, -1.0, 1.0]),
        np.diag([-1.0, 1.0, -1.0, 1.0]),
        np.diag([-1.0, -1.0, 1.0, 1.0]),
    ]
    return mesh, "pybullet_data/jenga/jenga.obj"


def _build_bunny() -> tuple[_Mesh, str]:
    path = _pybullet_file("bunny.obj")
    vertices, faces = load_mesh(path, unit="m")
    vertices = _fit_tabletop(vertices @ _Y_UP_TO_Z_UP.T, longest_m=0.120)
    return _Mesh(vertices, faces, _uniform(len(vertices), (150, 100, 200))), "pybullet_data/bunny.obj"


def _build_ring() -> tuple[_Mesh, str]:
    mesh = _torus(major_radius=0.040, minor_radius=0.015, major_sections=64, minor_sections=24)
    mesh.colors = _uniform(len(mesh.vertices), (60, 170, 90))
    # A uniform torus: any rotation about z, and the 180 deg flip about x (which, combined with
    # the rotations, gives the flip about every horizontal axis).
    mesh.symmetries_continuous = [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}]
    mesh.symmetries_discrete = [np.diag([1.0, -1.0, -1.0, 1.0])]
    return mesh, "procedural: torus R 40 mm, r 15 mm, 64 x 24 sections"


def _build_wedge() -> tuple[_Mesh, str]:
    path = _pybullet_file("toys/prism.obj")
    vertices, faces = load_mesh(path, unit="m")  # a shape-sorter toy, already metres, y-up
    vertices, faces = _merge_duplicate_vertices(vertices, faces)
    vertices = vertices @ _Y_UP_TO_Z_UP.T
    vertices = vertices - _bbox_centre(vertices)
    vertices, faces = _subdivide_to_edge(vertices, faces, _MAX_FLAT_EDGE_M)
    # A trapezoidal block standing on its wide base: a half turn about the vertical axis is its
    # one symmetry (the file's corners and triangulation are symmetric to its 1 um precision).
    mesh = _Mesh(vertices, faces, _uniform(len(vertices), (240, 140, 40)))
    mesh.symmetries_discrete = [np.diag([-1.0, -1.0, 1.0, 1.0])]
    return mesh, "pybullet_data/toys/prism.obj"


# --------------------------------------------------------------------------------------------
# User folder
# --------------------------------------------------------------------------------------------
def load_object_folder(
    folder: str | Path,
    unit: str,
    symmetries: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    recentre: bool = False,
    density_kg_m3: float = 1000.0,
    n_points: int = 1000,
) -> list[SynthObject]:
    """Objects from a folder of PLY/OBJ meshes, ids 1..N in sorted file-name order.

    The model frame of each file is kept by default: poses a user already has refer to it, and
    re-centring would silently shift them. Colours come from the file (PLY vertex colours, an
    OBJ texture sampled at the vertices, or its material colour), else from a fixed palette.
    A closed mesh whose faces wind inwards is re-wound outwards (the renderer culls back faces).

    Args:
        folder: Folder holding ``*.ply`` / ``*.obj`` (other files and subfolders are ignored).
        unit: Length unit of the files, one of ``"mm"``, ``"cm"``, ``"m"``.
        symmetries: ``{file stem: {"symmetries_discrete": [...], "symmetries_continuous":
            [...]}}``, BOP form, translations and offsets in ``unit``. Entries override, per
            stem, those of an optional ``symmetries.json`` in the folder (same form).
        recentre: Move each model frame to its bounding-box centre (symmetries follow).
        density_kg_m3: Density giving ``mass_kg`` from the mesh volume (the convex hull's when
            the mesh is not closed).
        n_points: Surface points sampled per model (``ObjectModel.points``).

    Returns:
        One :class:`SynthObject` per mesh file, metres.
    """
    scale = mesh_unit_scale(unit, " (the files' length unit)")
    if not isinstance(recentre, bool):
        raise TypeError(f"recentre must be a bool, got {type(recentre).__name__}")
    density = _check_density(density_kg_m3)
    check_int(n_points, "n_points", 1)
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"object folder not found: {folder}")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in _MESH_SUFFIXES)
    if not files:
        raise ValueError(f"object folder {folder} holds no mesh file; expected *.ply or *.obj")
    stems = [p.stem for p in files]
    repeated = sorted({s for s in stems if stems.count(s) > 1})
    if repeated:
        raise ValueError(f"object folder {folder} has several meshes named {repeated}; file stems must be unique")

    sym_by_stem = _read_symmetries_file(folder / SYMMETRIES_FILE, stems)
    if symmetries is not None:
        sym_by_stem.update(_check_symmetry_entries(symmetries, stems, "symmetries"))

    objects = []
    for obj_id, path in enumerate(files, start=1):
        vertices, faces = load_mesh(path, unit)
        if faces is None:
            raise ValueError(f"mesh file {path} has no faces (a point cloud); the generator needs a triangle mesh")
        colors, uv, texture = _read_appearance(path, len(vertices))
        if colors is None:
            colors = _uniform(len(vertices), _PALETTE[(obj_id - 1) % len(_PALETTE)])
        if _is_closed(vertices, faces) and _signed_volume(vertices, faces) < 0:
            faces = faces[:, ::-1].copy()
        sym = scale_symmetries(sym_by_stem.get(path.stem, {}), scale, path.stem)
        disc = [np.array(T, dtype=np.float64).reshape(4, 4) for T in sym.get("symmetries_discrete", [])]
        cont = [{"axis": s["axis"], "offset": np.asarray(s["offset"])} for s in sym.get("symmetries_continuous", [])]
        if recentre:
            centre = _bbox_centre(vertices)
            vertices = vertices - centre
            disc, cont = _shift_symmetries(disc, cont, centre)
        mesh = _Mesh(
            vertices, faces, colors, uv=uv, texture_path=texture, symmetries_discrete=disc, symmetries_continuous=cont
        )
        objects.append(_make_object(obj_id, path.stem, mesh, density, str(path), n_points=n_points))
    return objects


def _read_symmetries_file(path: Path, stems: Sequence[str]) -> dict[str, dict[str, Any]]:
    if not path.is_file():
        return {}
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from exc
    return _check_symmetry_entries(raw, stems, str(path))


def _check_symmetry_entries(raw: Any, stems: Sequence[str], where: str) -> dict[str, dict[str, Any]]:
    if not isinstance(raw, Mapping):
        raise TypeError(f"{where} must map file stems to symmetry entries, got {type(raw).__name__}")
    out = {}
    for stem, entry in raw.items():
        # A typo in a stem would silently drop a symmetry, so unknown stems are errors.
        if stem not in stems:
            raise ValueError(f"{where} names {stem!r}, which is no mesh of the folder; meshes: {sorted(stems)}")
        if not isinstance(entry, Mapping):
            raise ValueError(f"{where}[{stem!r}] must be an object with {_SYMMETRY_KEYS}, got {entry!r}")
        unknown = sorted(set(entry) - set(_SYMMETRY_KEYS))
        if unknown:
            raise ValueError(f"{where}[{stem!r}] has unknown keys {unknown}; expected {_SYMMETRY_KEYS}")
        for key in _SYMMETRY_KEYS:
            if not isinstance(entry.get(key, []), (list, tuple)):
                raise ValueError(f"{where}[{stem!r}] {key} must be a list, got {type(entry[key]).__name__}")
        out[stem] = dict(entry)
    return out


def _shift_symmetries(
    disc: list[np.ndarray], cont: list[dict[str, Any]], centre: np.ndarray
) -> tuple[list[np.ndarray], list[dict[str, Any]]]:
    """Express symmetries in the frame y = x - centre: t' = R c + t - c, offset' = offset - c."""
    shifted = []
    for T in disc:
        T = T.copy()
        T[:3, 3] = T[:3, :3] @ centre + T[:3, 3] - centre
        shifted.append(T)
    return shifted, [{"axis": s["axis"], "offset": np.asarray(s["offset"]) - centre} for s in cont]


# --------------------------------------------------------------------------------------------
# BOP model files
# --------------------------------------------------------------------------------------------
def write_bop_models(objects: Sequence[SynthObject], models_dir: str | Path) -> Path:
    """Write ``obj_XXXXXX.ply`` (mm) and ``models_info.json`` for the objects, atomically.

    A PLY is binary little-endian: per vertex ``x y z`` (mm), ``nx ny nz`` (area-weighted,
    unit), ``red green blue`` (uchar) and, for a textured object, ``texture_u texture_v`` with
    the texture copied beside it as ``obj_XXXXXX.<ext>`` and named in a ``TextureFile`` comment
    (the BOP convention); faces as ``vertex_indices``. ``uni6d.models3d.load_bop_models``
    reads the folder back to the same vertices (exactly: they are float32 mm already).
    Files of other objects already in the folder are left alone; ``models_info.json`` lists
    exactly ``objects``.

    Returns:
        ``models_dir``.
    """
    from uni6d.data.bop import write_models_info  # data/ imports heavier modules than this one needs

    if isinstance(objects, SynthObject) or not isinstance(objects, Sequence):
        raise TypeError(f"objects must be a sequence of SynthObject, got {type(objects).__name__}")
    if not objects:
        raise ValueError("objects must hold at least one SynthObject, got none")
    for k, obj in enumerate(objects):
        if not isinstance(obj, SynthObject):
            raise TypeError(f"objects[{k}] must be a SynthObject, got {type(obj).__name__}")
    ids = [obj.obj_id for obj in objects]
    repeated = sorted({i for i in ids if ids.count(i) > 1})
    if repeated:
        raise ValueError(f"objects must have distinct obj_ids, got {repeated} more than once")

    models_dir = Path(models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    for obj in objects:
        stem = f"obj_{obj.obj_id:06d}"
        texture_name = None
        if obj.texture_path is not None:
            texture_name = stem + obj.texture_path.suffix.lower()
            with atomic_write(models_dir / texture_name, "wb") as f, open(obj.texture_path, "rb") as src:
                shutil.copyfileobj(src, f)
        with atomic_write(models_dir / f"{stem}.ply", "wb") as f:
            f.write(_ply_bytes(obj, texture_name))
    write_models_info(models_dir / "models_info.json", {obj.obj_id: obj.model for obj in objects})
    return models_dir


def _ply_bytes(obj: SynthObject, texture_name: str | None) -> bytes:
    vertices, faces = obj.model.vertices, obj.model.faces
    fields = [
        ("x", "<f4"),
        ("y", "<f4"),
        ("z", "<f4"),
        ("nx", "<f4"),
        ("ny", "<f4"),
        ("nz", "<f4"),
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
    ]
    if obj.uv is not None:
        fields += [("texture_u", "<f4"), ("texture_v", "<f4")]
    vert = np.empty(len(vertices), dtype=fields)
    xyz_mm = (vertices * MM_PER_M).astype(np.float32)
    normals = _vertex_normals(vertices, faces).astype(np.float32)
    for k, axis in enumerate("xyz"):
        vert[axis] = xyz_mm[:, k]
        vert["n" + axis] = normals[:, k]
    for k, channel in enumerate(("red", "green", "blue")):
        vert[channel] = obj.vertex_colors[:, k]
    if obj.uv is not None:
        vert["texture_u"], vert["texture_v"] = obj.uv[:, 0], obj.uv[:, 1]
    face = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = faces

    kind = {"<f4": "float", "u1": "uchar"}
    printable = "".join(ch if " " <= ch <= "~" else "?" for ch in obj.name)  # the header is ASCII lines
    header = [
        "ply",
        "format binary_little_endian 1.0",
        f"comment uni6d synthetic object {printable}, millimetres, model frame",
    ]
    if texture_name is not None:
        header.append(f"comment TextureFile {texture_name}")
    header.append(f"element vertex {len(vertices)}")
    header += [f"property {kind[dtype]} {name}" for name, dtype in fields]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vert.tobytes() + face.tobytes()


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) unit vertex normals, area-weighted mean of the adjacent faces' (0 if none)."""
    v = vertices[faces]
    face_n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])  # length = 2 x area: area weights
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_n)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------
def _make_object(obj_id: int, name: str, mesh: _Mesh, density: float, source: str, n_points: int = 1000) -> SynthObject:
    vertices = _float32_mm(mesh.vertices)
    volume = _closed_volume(vertices, mesh.faces)
    model = ObjectModel.from_mesh(
        obj_id,
        name,
        vertices,
        mesh.faces,
        n_points=n_points,
        symmetries_discrete=mesh.symmetries_discrete,
        symmetries_continuous=mesh.symmetries_continuous,
    )
    return SynthObject(
        obj_id=obj_id,
        name=name,
        model=model,
        vertex_colors=mesh.colors,
        texture_path=mesh.texture_path,
        uv=mesh.uv,
        mass_kg=volume * density,
        source=source,
    )


def _float32_mm(vertices: np.ndarray) -> np.ndarray:
    """Round metres to the float32 millimetres a PLY holds, then back, as the BOP reader does."""
    mm = (np.asarray(vertices, dtype=np.float64) * MM_PER_M).astype(np.float32)
    return mm.astype(np.float64) * M_PER_MM


def _pybullet_file(relative: str) -> Path:
    import pybullet_data  # ships with pybullet, a dependency of the package

    path = Path(pybullet_data.getDataPath()) / relative
    if not path.is_file():
        raise FileNotFoundError(f"pybullet_data mesh not found: {path} (is pybullet installed in full?)")
    return path


def _read_appearance(path: Path, n_vertices: int) -> tuple[np.ndarray | None, np.ndarray | None, Path | None]:
    """Vertex colours (N, 3) uint8, uv (N, 2) and texture file of a mesh file, when it has them.

    Read in a second pass over the file (``load_mesh`` gives the geometry); anything whose
    vertex count differs from the geometry's is not used.
    """
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=False)
        if isinstance(loaded, trimesh.Scene):
            loaded = loaded.to_mesh()
    except Exception:  # the geometry pass already read the file; colours are optional
        return None, None, None
    visual = getattr(loaded, "visual", None)
    if visual is None or len(getattr(loaded, "vertices", ())) != n_vertices:
        return None, None, None
    if visual.kind in ("vertex", "face"):
        return np.asarray(visual.vertex_colors)[:, :3].astype(np.uint8), None, None
    if visual.kind == "texture":
        material = visual.material
        uv = None if visual.uv is None else np.asarray(visual.uv, dtype=np.float64)
        texture = _obj_texture_file(path) if path.suffix.lower() == ".obj" else _ply_texture_file(path)
        if getattr(material, "image", None) is not None and uv is not None and len(uv) == n_vertices:
            colors = np.asarray(visual.to_color().vertex_colors)[:, :3].astype(np.uint8)
            if texture is not None:
                return colors, uv, texture
            return colors, None, None
        main = getattr(material, "main_color", None)
        if main is not None:
            return _uniform(n_vertices, tuple(int(c) for c in np.asarray(main)[:3])), None, None
    return None, None, None


def _obj_texture_file(path: Path) -> Path | None:
    """The ``map_Kd`` image of an OBJ's material library, when it names exactly one that exists."""
    images = set()
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        if line.startswith("mtllib "):
            mtl = path.parent / line.split(None, 1)[1].strip()
            if mtl.is_file():
                for mline in mtl.read_text(encoding="utf-8", errors="replace").splitlines():
                    parts = mline.strip().split(None, 1)
                    if len(parts) == 2 and parts[0] == "map_Kd":
                        images.add((mtl.parent / parts[1].strip()).resolve())
    if len(images) == 1:
        image = images.pop()
        return image if image.is_file() else None
    return None


def _ply_texture_file(path: Path) -> Path | None:
    """The image a PLY names in a ``comment TextureFile`` header line (BOP), when it exists."""
    with open(path, "rb") as f:
        for line in f:
            words = line.decode("ascii", errors="replace").split()
            if words == ["end_header"]:
                break
            if words[:2] == ["comment", "TextureFile"] and len(words) > 2:
                image = path.parent / " ".join(words[2:])
                return image if image.is_file() else None
    return None


def _fit_tabletop(
    vertices: np.ndarray, longest_m: float | None = None, size_m: Sequence[float] | None = None
) -> np.ndarray:
    """Centre on the bounding box and scale: uniformly to ``longest_m``, or per axis to ``size_m``."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centred = vertices - (lo + hi) / 2
    if size_m is not None:
        return centred * (np.asarray(size_m, dtype=np.float64) / (hi - lo))
    return centred * (longest_m / float(np.max(hi - lo)))


def _bbox_centre(vertices: np.ndarray) -> np.ndarray:
    return (vertices.min(axis=0) + vertices.max(axis=0)) / 2


def _uniform(n: int, rgb: tuple[int, int, int]) -> np.ndarray:
    return np.tile(np.asarray(rgb, dtype=np.uint8), (n, 1))


def _merge_duplicate_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices with identical coordinates, keeping first-occurrence order."""
    _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # unique rows in the order they first appear
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return vertices[first[order]], rank[inverse.reshape(-1)][faces]


def _subdivide_to_edge(vertices: np.ndarray, faces: np.ndarray, max_edge_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Split every face into four (shared edge midpoints) until no edge exceeds ``max_edge_m``.

    All faces at once, so no T-junction (a crack the rasteriser can see through) appears.
    """
    import trimesh

    while True:
        v = vertices[faces]
        longest = np.max(np.linalg.norm(v - np.roll(v, 1, axis=1), axis=2))
        if longest <= max_edge_m:
            return vertices, faces
        vertices, faces = trimesh.remesh.subdivide(vertices, faces)


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Divergence-theorem volume; positive when a closed surface's faces wind outwards."""
    v = vertices[faces]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def _closed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume of the surface, or of its convex hull when the surface gives no sensible one."""
    from scipy.spatial import ConvexHull

    hull = float(ConvexHull(vertices).volume)
    volume = _signed_volume(vertices, faces)
    # An open or inside-out surface gives a meaningless signed volume; the hull bounds it.
    return volume if 0.0 < volume <= hull * 1.001 else hull


def _is_closed(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether every edge (vertices merged by position) is shared by exactly two faces."""
    _, inverse = np.unique(vertices, axis=0, return_inverse=True)
    f = inverse.reshape(-1)[faces]
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def _revolved_can(
    radius: float,
    height: float,
    sections: int,
    bands: Sequence[tuple[float, float, tuple[int, int, int]]],
    bottom_rgb: tuple[int, int, int],
    top_rgb: tuple[int, int, int],
) -> _Mesh:
    """A closed cylinder about z, centred at the origin, side split into coloured bands.

    Each band and cap has its own vertices (so colours and normals stay sharp at the seams);
    rings are at most ``_MAX_FLAT_EDGE_M`` apart along z and across the caps.
    """
    theta = 2.0 * math.pi * np.arange(sections) / sections
    circle = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    nxt = (np.arange(sections) + 1) % sections
    parts: list[tuple[np.ndarray, np.ndarray, tuple[int, int, int]]] = []
    for z0, z1, rgb in bands:
        n_seg = max(1, math.ceil((z1 - z0) / _MAX_FLAT_EDGE_M - 1e-9))
        z = np.linspace(z0, z1, n_seg + 1)
        verts = np.concatenate([np.column_stack([radius * circle, np.full(sections, zk)]) for zk in z])
        tris = []
        for k in range(n_seg):
            a, b = k * sections + np.arange(sections), k * sections + nxt
            c, d = b + sections, a + sections
            tris += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]  # outward: (+theta) x (+z)
        parts.append((verts, np.concatenate(tris), rgb))
    n_rings = max(1, math.ceil(radius / _MAX_FLAT_EDGE_M - 1e-9))
    for z, rgb, up in ((-height / 2, bottom_rgb, False), (height / 2, top_rgb, True)):
        verts = [np.array([[0.0, 0.0, z]])]
        tris = [np.stack([np.zeros(sections, int), 1 + np.arange(sections), 1 + nxt], 1)]
        for k in range(1, n_rings + 1):
            verts.append(np.column_stack([radius * k / n_rings * circle, np.full(sections, z)]))
            if k > 1:
                inner, outer = 1 + (k - 2) * sections, 1 + (k - 1) * sections
                i0, i1 = inner + np.arange(sections), inner + nxt
                o0, o1 = outer + np.arange(sections), outer + nxt
                tris += [np.stack([i0, o0, o1], 1), np.stack([i0, o1, i1], 1)]
        tris = np.concatenate(tris)
        parts.append((np.concatenate(verts), tris if up else tris[:, ::-1], rgb))
    return _join(parts)


def _torus(major_radius: float, minor_radius: float, major_sections: int, minor_sections: int) -> _Mesh:
    """A closed torus about z, centred at the origin; its vertex grid is symmetric under
    theta -> -theta, phi -> -phi (the flip about x) and under rotations by 2 pi / major_sections."""
    theta = 2.0 * math.pi * np.arange(major_sections) / major_sections
    phi = 2.0 * math.pi * np.arange(minor_sections) / minor_sections
    t, p = np.meshgrid(theta, phi, indexing="ij")  # (major, minor)
    ring = major_radius + minor_radius * np.cos(p)
    verts = np.stack([ring * np.cos(t), ring * np.sin(t), minor_radius * np.sin(p)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(major_sections), np.arange(minor_sections), indexing="ij")
    i1, j1 = (i + 1) % major_sections, (j + 1) % minor_sections
    a, b = i * minor_sections + j, i1 * minor_sections + j
    c, d = i1 * minor_sections + j1, i * minor_sections + j1
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return _Mesh(verts, faces.astype(np.int64), _uniform(len(verts), (178, 178, 178)))


def _join(parts: Sequence[tuple[np.ndarray, np.ndarray, tuple[int, int, int]]]) -> _Mesh:
    vertices, faces, colors, offset = [], [], [], 0
    for verts, tris, rgb in parts:
        vertices.append(verts)
        faces.append(tris + offset)
        colors.append(_uniform(len(verts), rgb))
        offset += len(verts)
    return _Mesh(np.concatenate(vertices), np.concatenate(faces).astype(np.int64), np.concatenate(colors))


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------
def _check_density(density: Any) -> float:
    if isinstance(density, bool) or not isinstance(density, (int, float, np.integer, np.floating)):
        raise TypeError(f"density_kg_m3 must be a number, got {type(density).__name__}")
    if not (math.isfinite(density) and density > 0):
        raise ValueError(f"density_kg_m3 must be a finite density > 0 in kg/m^3, got {density!r}")
    return float(density)


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a
