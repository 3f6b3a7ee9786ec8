"""Object models: mesh loading, surface points, diameter, bounding box and symmetries.

Everything here is in metres in the model frame. Millimetres exist only in the files
(BOP ``obj_XXXXXX.ply`` and ``models_info.json``) and are converted once, on reading, by the
unit the caller states (``load_mesh``) or the format fixes (BOP: mm).

Symmetries follow the BOP ``models_info.json`` form: a discrete symmetry is a 4x4 transform
``[R | t]`` (``x' = R x + t``, model frame), a continuous one an ``axis`` through an ``offset``
point. ``symmetry_transformations`` expands both into the finite set that BOP's
``misc.get_symmetry_transformations`` defines, so losses and metrics agree with the BOP toolkit.

This module is the one mesh and symmetry reader: :mod:`uni6d.synth.objects` loads its user
meshes with ``load_mesh`` / ``mesh_unit_scale`` and converts their symmetries with
``scale_symmetries``, as ``load_models_info`` does for BOP files.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from uni6d.conventions import M_PER_MM
from uni6d.geometry import axis_angle_to_matrix
from uni6d.geometry.checks import check_integer, check_point_set

__all__ = [
    "MESH_UNITS",
    "ObjectModel",
    "load_mesh",
    "sample_points",
    "farthest_point_sampling",
    "compute_diameter",
    "compute_bbox",
    "mesh_unit_scale",
    "symmetry_transformations",
    "scale_symmetries",
    "load_models_info",
    "load_bop_models",
]

# Metres per file unit. The unit is always stated by the caller: a mesh file carries no unit,
# and guessing from its size confuses a 50 mm brick with a 50 m one.
MESH_UNITS: dict[str, float] = {"m": 1.0, "cm": 1e-2, "mm": M_PER_MM}

_MESH_EXTENSIONS = (".ply", ".obj")

# No object in this field is 10 m across; a larger symmetry offset or diameter means mm.
_MAX_PLAUSIBLE_MODEL_SIZE_M = 10.0

# Up to this many points the diameter is a brute-force pass over all pairs; above it only the
# convex-hull vertices are compared (the farthest pair of a set is always a pair of hull vertices).
_DIAMETER_BRUTE_FORCE_MAX_POINTS = 4096

# Entries (float64) of one block of the pairwise-distance matrix: 2**22 -> 32 MiB.
_DIAMETER_BLOCK_ELEMENTS = 2**22

_BOP_LENGTH_KEYS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


# --------------------------------------------------------------------------------------------
# Container
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ObjectModel:
    """One rigid object model, model frame, metres.

    Fields cannot be reassigned and the arrays are read-only (a model is shared by every frame
    of a dataset, so an in-place edit would silently change them all); take ``np.array(...)``
    for a writable copy.

    Attributes:
        obj_id: Dataset object id (BOP ``obj_id``).
        name: Human-readable name (BOP: ``obj_000001``).
        vertices: (N, 3) float64 m, mesh vertices.
        faces: (F, 3) int64 vertex indices, or None for a point-cloud model.
        points: (P, 3) float64 m, the sampled points used by losses and metrics.
        diameter: Largest distance between two vertices, m.
        bbox_min: (3,) float64 m, minimum corner of the axis-aligned box of the vertices.
        bbox_size: (3,) float64 m, its extent along x, y, z.
        symmetries_discrete: (4, 4) float64 transforms ``x' = R x + t`` with t in m.
        symmetries_continuous: dicts with ``axis`` (3,) (unit length) and ``offset`` (3,) m.
    """

    obj_id: int
    name: str
    vertices: np.ndarray
    faces: np.ndarray | None
    points: np.ndarray
    diameter: float
    bbox_min: np.ndarray
    bbox_size: np.ndarray
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)
    symmetries_continuous: list[dict[str, np.ndarray]] = field(default_factory=list)

    def __post_init__(self) -> None:
        check_integer(self.obj_id, "obj_id")
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {type(self.name).__name__}")
        vertices = check_point_set(self.vertices, "vertices")
        faces = None if self.faces is None else _check_faces(self.faces, len(vertices), "faces")
        points = check_point_set(self.points, "points")
        diameter = float(self.diameter)
        if not (math.isfinite(diameter) and diameter >= 0.0):
            raise ValueError(f"diameter must be a finite length >= 0 in metres, got {self.diameter!r}")
        bbox_min = _check_vector3(self.bbox_min, "bbox_min")
        bbox_size = _check_vector3(self.bbox_size, "bbox_size")
        sym_disc, sym_cont = _parse_symmetries(
            {"symmetries_discrete": self.symmetries_discrete, "symmetries_continuous": self.symmetries_continuous},
            source=f"ObjectModel {self.obj_id}",
        )
        frozen = {
            "obj_id": int(self.obj_id),
            "vertices": _read_only(vertices),
            "faces": None if faces is None else _read_only(faces),
            "points": _read_only(points),
            "diameter": diameter,
            "bbox_min": _read_only(bbox_min),
            "bbox_size": _read_only(bbox_size),
            "symmetries_discrete": [_read_only(T) for T in sym_disc],
            "symmetries_continuous": [
                {"axis": _read_only(s["axis"]), "offset": _read_only(s["offset"])} for s in sym_cont
            ],
        }
        for key, value in frozen.items():
            object.__setattr__(self, key, value)

    @classmethod
    def from_mesh(
        cls,
        obj_id: int,
        name: str,
        vertices: np.ndarray,
        faces: np.ndarray | None,
        *,
        n_points: int = 1000,
        seed: int = 0,
        diameter: float | None = None,
        symmetries_discrete: Sequence[Any] = (),
        symmetries_continuous: Sequence[Mapping[str, Any]] = (),
    ) -> "ObjectModel":
        """Build a model from a mesh in metres: samples ``points``, computes box and diameter.

        Args:
            vertices: (N, 3) m, model frame. faces: (F, 3) int or None.
            n_points: Number of ``points`` sampled by ``sample_points``.
            diameter: m; computed from the vertices when None.
            symmetries_*: BOP form in metres (see ``symmetry_transformations``).
        """
        vertices = check_point_set(vertices, "vertices")
        bbox_min, bbox_size = compute_bbox(vertices)
        return cls(
            obj_id=obj_id,
            name=name,
            vertices=vertices,
            faces=faces,
            points=sample_points(vertices, faces, n_points, seed),
            diameter=compute_diameter(vertices) if diameter is None else diameter,
            bbox_min=bbox_min,
            bbox_size=bbox_size,
            symmetries_discrete=list(symmetries_discrete),
            symmetries_continuous=list(symmetries_continuous),
        )

    @property
    def is_symmetric(self) -> bool:
        """True when the model lists any discrete or continuous symmetry."""
        return bool(self.symmetries_discrete or self.symmetries_continuous)

    def symmetry_transformations(self, max_sym_disc_step: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
        """This model's symmetry set, identity first; see the module-level function.

        Returns:
            R: (S, 3, 3) float64. t: (S, 3) float64 m, model frame (``x' = R x + t``).
        """
        return symmetry_transformations(
            {"symmetries_discrete": self.symmetries_discrete, "symmetries_continuous": self.symmetries_continuous},
            max_sym_disc_step,
        )


# --------------------------------------------------------------------------------------------
# Mesh files
# --------------------------------------------------------------------------------------------
def load_mesh(path: str | Path, unit: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a PLY or OBJ mesh and convert it to metres.

    A multi-part file (an OBJ with several objects or materials) is concatenated into one
    mesh with its parts' transforms applied. Vertices are not merged or re-centred: a PLY keeps
    its vertex list and order; an OBJ's parts may come back in another order.

    Args:
        path: ``.ply`` or ``.obj`` file.
        unit: The file's length unit, one of ``MESH_UNITS`` ("mm", "cm", "m"); required,
            because a mesh file does not record it.

    Returns:
        vertices: (N, 3) float64 m, model frame.
        faces: (F, 3) int64 vertex indices, or None if the file has no faces (point cloud).
    """
    scale = mesh_unit_scale(unit)
    path = Path(path)
    if path.suffix.lower() not in _MESH_EXTENSIONS:
        raise ValueError(
            f"mesh file {path} has unsupported extension {path.suffix!r}; expected one of {_MESH_EXTENSIONS}"
        )
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")

    import trimesh  # a heavy import, only needed here

    try:
        # process=False keeps the file's vertices and their order (no merging, no re-centring).
        loaded = trimesh.load(str(path), process=False)
        if isinstance(loaded, trimesh.Scene):
            loaded = loaded.to_mesh()
    except Exception as exc:  # trimesh raises many types; the caller needs the file name
        raise ValueError(f"could not read mesh file {path}: {exc}") from exc

    # A faceless PLY loads as a PointCloud, which has vertices but no faces attribute.
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if vertices.ndim != 2 or vertices.shape[0] == 0 or vertices.shape[1] != 3:
        raise ValueError(f"mesh file {path} is empty: no vertices were read")
    if not np.all(np.isfinite(vertices)):
        raise ValueError(f"mesh file {path} has non-finite vertex coordinates")
    return vertices * scale, (faces if len(faces) else None)


def mesh_unit_scale(unit: Any, hint: str = "") -> float:
    """Metres per ``unit``, one of ``MESH_UNITS`` (a mesh file records no unit: the caller states it).

    ``hint`` follows the choices in the ValueError (e.g. ``" (the files' length unit)"``).
    """
    if not isinstance(unit, str):
        raise TypeError(f"unit must be a str, one of {sorted(MESH_UNITS)}, got {type(unit).__name__}")
    if unit not in MESH_UNITS:
        raise ValueError(f"unit must be one of {sorted(MESH_UNITS)}{hint}, got {unit!r}")
    return MESH_UNITS[unit]


# --------------------------------------------------------------------------------------------
# Points, diameter, box
# --------------------------------------------------------------------------------------------
def sample_points(vertices: np.ndarray, faces: np.ndarray | None, n: int, seed: int) -> np.ndarray:
    """Sample ``n`` model points, deterministic given ``seed``.

    With faces: uniform on the surface (a face is drawn with probability proportional to its
    area, then a uniform point in it). Without faces: a random subset of the vertices without
    replacement; if ``n`` exceeds the vertex count, all vertices plus random repeats.

    Args:
        vertices: (N, 3) m, model frame. faces: (F, 3) int, None or empty.
        n: Number of points, >= 1. seed: Seed of ``numpy.random.default_rng``.

    Returns:
        (n, 3) float64 m, model frame.
    """
    vertices = check_point_set(vertices, "vertices")
    n = check_integer(n, "n", 1)
    check_integer(seed, "seed")
    rng = np.random.default_rng(int(seed))

    if faces is None or len(faces) == 0:
        n_vert = len(vertices)
        if n <= n_vert:
            return vertices[rng.choice(n_vert, size=n, replace=False)]
        extra = rng.choice(n_vert, size=n - n_vert, replace=True)
        return vertices[np.concatenate([rng.permutation(n_vert), extra])]

    faces = _check_faces(faces, len(vertices), "faces")
    tri = vertices[faces]  # (F, 3 corners, 3)
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = float(areas.sum())
    if not total > 0.0:
        raise ValueError("faces span zero surface area (all triangles are degenerate); pass faces=None")
    face_ids = rng.choice(len(faces), size=n, p=areas / total)
    # Uniform in a triangle: sqrt on the first variate makes the density area-uniform.
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    w = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=1)  # barycentric, (n, 3)
    return np.einsum("nk,nkd->nd", w, tri[face_ids])


def farthest_point_sampling(points: np.ndarray, n: int, start_index: int = 0) -> np.ndarray:
    """Greedy farthest point sampling: each new point is the one farthest from those chosen.

    O(n * N) time, O(N) memory. Deterministic; ties go to the lowest index.

    Args:
        points: (N, 3) m. n: Number to pick, 1 <= n <= N. start_index: The first pick.

    Returns:
        (n,) int64 indices into ``points``, in the order picked.
    """
    points = check_point_set(points, "points")
    n = check_integer(n, "n", 1)
    if n > len(points):
        raise ValueError(f"n must be <= the number of points ({len(points)}), got {n}")
    if not 0 <= start_index < len(points):
        raise ValueError(f"start_index must be in [0, {len(points)}), got {start_index}")
    picked = np.empty(n, dtype=np.int64)
    picked[0] = start_index
    dist2 = np.sum((points - points[start_index]) ** 2, axis=1)
    for k in range(1, n):
        picked[k] = int(np.argmax(dist2))
        np.minimum(dist2, np.sum((points - points[picked[k]]) ** 2, axis=1), out=dist2)
    return picked


def compute_diameter(points: np.ndarray, brute_force_max_points: int = _DIAMETER_BRUTE_FORCE_MAX_POINTS) -> float:
    """Largest distance between two points of the set (BOP's model diameter), exact.

    Up to ``brute_force_max_points`` points every pair is compared, in memory-bounded blocks.
    Above it only the convex-hull vertices (and the points Qhull reports as coplanar with a
    hull facet) are compared: the farthest pair of a set is a pair of hull vertices, so the
    result is the same. Degenerate (flat) sets fall back to the brute force.

    Args:
        points: (N, 3) m (any length unit; the result has the same one).
        brute_force_max_points: Size up to which all pairs are compared.

    Returns:
        Diameter in the unit of ``points``; 0.0 for a single point.
    """
    points = check_point_set(points, "points")
    if len(points) > brute_force_max_points and len(points) > 4:
        from scipy.spatial import ConvexHull, QhullError

        try:
            # "Qc" (also a scipy default) keeps the points near a facet in hull.coplanar;
            # they are candidates too, so Qhull's roundoff merging cannot drop an endpoint.
            hull = ConvexHull(points, qhull_options="Qbb Qc Qz Q12")
            keep = np.union1d(hull.vertices, hull.coplanar[:, 0] if len(hull.coplanar) else [])
            points = points[keep.astype(np.int64)]
        except QhullError:
            pass  # flat or collinear: no 3D hull, compare all pairs
    return _max_pairwise_distance(points)


def _max_pairwise_distance(points: np.ndarray) -> float:
    from scipy.spatial.distance import cdist

    n = len(points)
    rows = max(1, _DIAMETER_BLOCK_ELEMENTS // n)
    best = 0.0
    for start in range(0, n, rows):
        # Pairs (i, j) with j >= start cover every unordered pair once over the blocks.
        block = cdist(points[start : start + rows], points[start:], "euclidean")
        best = max(best, float(block.max()))
    return best


def compute_bbox(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounding box (BOP ``min_*`` and ``size_*``).

    Args:
        points: (N, 3) m, model frame.

    Returns:
        bbox_min: (3,) float64 m. bbox_size: (3,) float64 m (max - min).
    """
    points = check_point_set(points, "points")
    lo = points.min(axis=0)
    return lo, points.max(axis=0) - lo


# --------------------------------------------------------------------------------------------
# Symmetries
# --------------------------------------------------------------------------------------------
def symmetry_transformations(
    model_info: Mapping[str, Any], max_sym_disc_step: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """Finite set of symmetry transformations of an object, as BOP defines it.

    ``misc.get_symmetry_transformations`` of the BOP toolkit, reproduced:

    * discrete: the identity, then each listed ``[R | t]``;
    * continuous: ``n = ceil(pi / max_sym_disc_step)`` rotations by ``i * 2 pi / n``,
      ``i = 0 .. n-1`` (so the identity is included), about ``axis`` through ``offset``:
      ``t = -R offset + offset``. ``max_sym_disc_step`` is the largest step, as a fraction of
      the diameter, of the point farthest from the axis; that point is at most half a diameter
      away, so the diameter cancels and ``n`` does not depend on it (315 for 0.01);
    * combined: for each discrete ``(Rd, td)`` (outer) and each continuous ``(Rc, tc)``
      (inner), ``R = Rc Rd``, ``t = Rc td + tc``. Without continuous symmetries the discrete
      set is returned as is. Entry 0 is always the identity.

    Args:
        model_info: BOP ``models_info`` entry in METRES (see ``load_models_info``):
            ``symmetries_discrete``: 16-number row-major 4x4 lists (or (4, 4) arrays), t in m;
            ``symmetries_continuous``: ``{"axis": (3,), "offset": (3,) m}`` (offset defaults
            to the origin). Both keys are optional; other keys are ignored.
        max_sym_disc_step: Fraction of the diameter, > 0.

    Returns:
        R: (S, 3, 3) float64. t: (S, 3) float64 m, model frame (``x' = R x + t``).
    """
    if not isinstance(max_sym_disc_step, (int, float, np.floating, np.integer)) or isinstance(max_sym_disc_step, bool):
        raise TypeError(f"max_sym_disc_step must be a number, got {type(max_sym_disc_step).__name__}")
    if not (math.isfinite(max_sym_disc_step) and max_sym_disc_step > 0):
        raise ValueError(f"max_sym_disc_step must be a finite number > 0, got {max_sym_disc_step!r}")
    sym_disc, sym_cont = _parse_symmetries(model_info, source="model_info")
    diameter = model_info.get("diameter") if isinstance(model_info, Mapping) else None
    if isinstance(diameter, (int, float)) and diameter > _MAX_PLAUSIBLE_MODEL_SIZE_M:
        raise ValueError(
            f"model_info diameter is {diameter:g}; model_info must be in metres "
            f"(convert a BOP models_info.json with load_models_info)"
        )

    R_disc = np.stack([np.eye(3)] + [T[:3, :3] for T in sym_disc])
    t_disc = np.stack([np.zeros(3)] + [T[:3, 3] for T in sym_disc])
    if not sym_cont:
        return R_disc, t_disc

    n_steps = int(math.ceil(math.pi / max_sym_disc_step))
    angles = np.arange(n_steps) * (2.0 * math.pi / n_steps)
    R_cont, t_cont = [], []
    for sym in sym_cont:
        R = axis_angle_to_matrix(angles[:, None] * sym["axis"])  # (n, 3, 3)
        R_cont.append(R)
        t_cont.append(sym["offset"] - R @ sym["offset"])
    R_c = np.concatenate(R_cont)  # (C, 3, 3)
    t_c = np.concatenate(t_cont)  # (C, 3)

    # Discrete outer, continuous inner: index = d * C + c.
    R_all = np.einsum("cij,djk->dcik", R_c, R_disc).reshape(-1, 3, 3)
    t_all = (np.einsum("cij,dj->dci", R_c, t_disc) + t_c[None]).reshape(-1, 3)
    return R_all, t_all


def _parse_symmetries(
    model_info: Mapping[str, Any], source: str
) -> tuple[list[np.ndarray], list[dict[str, np.ndarray]]]:
    """Validate BOP-form symmetries (metres) -> ((4, 4) arrays, {axis unit (3,), offset (3,)})."""
    if not isinstance(model_info, Mapping):
        raise TypeError(f"{source} must be a dict (a BOP models_info entry), got {type(model_info).__name__}")
    disc_in = model_info.get("symmetries_discrete")
    cont_in = model_info.get("symmetries_continuous")
    # None/absent means none; an (S, 4, 4) array is a list of transforms.
    disc_in = [] if disc_in is None else list(disc_in) if isinstance(disc_in, np.ndarray) else disc_in
    cont_in = [] if cont_in is None else cont_in
    if not isinstance(disc_in, (list, tuple)):
        raise ValueError(f"{source} symmetries_discrete must be a list, got {type(disc_in).__name__}")
    if not isinstance(cont_in, (list, tuple)):
        raise ValueError(f"{source} symmetries_continuous must be a list, got {type(cont_in).__name__}")

    disc: list[np.ndarray] = []
    for k, sym in enumerate(disc_in):
        T = _as_float_array(sym, f"{source} symmetries_discrete[{k}]")
        if T.size != 16:
            raise ValueError(
                f"{source} symmetries_discrete[{k}] must hold 16 numbers (a row-major 4x4 [R|t]), got {T.size}"
            )
        T = T.reshape(4, 4)
        if np.max(np.abs(T[:3, 3])) > _MAX_PLAUSIBLE_MODEL_SIZE_M:
            raise ValueError(
                f"{source} symmetries_discrete[{k}] translation {T[:3, 3].tolist()} looks like "
                f"millimetres; it must be in metres"
            )
        disc.append(T)

    cont: list[dict[str, np.ndarray]] = []
    for k, sym in enumerate(cont_in):
        name = f"{source} symmetries_continuous[{k}]"
        if not isinstance(sym, Mapping) or "axis" not in sym:
            raise ValueError(f"{name} must be a dict with 'axis' (3,) and 'offset' (3,) m, got {sym!r}")
        axis = _as_float_array(sym["axis"], f"{name} axis")
        offset = _as_float_array(sym.get("offset", (0.0, 0.0, 0.0)), f"{name} offset")
        if axis.shape != (3,) or offset.shape != (3,):
            raise ValueError(f"{name} axis and offset must have 3 numbers, got {axis.shape} and {offset.shape}")
        norm = float(np.sqrt(axis @ axis))
        if not norm > 0.0:
            raise ValueError(f"{name} axis must be non-zero, got {axis.tolist()}")
        if np.max(np.abs(offset)) > _MAX_PLAUSIBLE_MODEL_SIZE_M:
            raise ValueError(f"{name} offset {offset.tolist()} looks like millimetres; it must be in metres")
        cont.append({"axis": axis / norm, "offset": offset})
    return disc, cont


# --------------------------------------------------------------------------------------------
# BOP models
# --------------------------------------------------------------------------------------------
def load_models_info(path: str | Path) -> dict[int, dict[str, Any]]:
    """Read a BOP ``models_info.json`` (mm) and convert its lengths to metres.

    Converted: ``diameter``, ``min_*``, ``size_*``, the translation of every
    ``symmetries_discrete`` transform and every continuous ``offset``. Discrete symmetries stay
    16-number row-major lists and continuous ones ``{"axis", "offset"}`` dicts, so an entry can
    be passed to ``symmetry_transformations`` as is. Other keys are copied unchanged.

    Returns:
        {obj_id: entry in metres}.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"models_info file not found: {path}")
    try:
        with open(path, encoding="utf-8") as f:
            raw = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from exc
    if not isinstance(raw, dict):
        raise ValueError(f"{path} must hold a JSON object {{obj_id: info}}, got {type(raw).__name__}")

    out: dict[int, dict[str, Any]] = {}
    for key, entry in raw.items():
        try:
            obj_id = int(key)
        except ValueError:
            raise ValueError(f"{path}: object keys must be integer ids, got {key!r}") from None
        where = f"{path} object {obj_id}"
        if not isinstance(entry, dict):
            raise ValueError(f"{where} must be a JSON object, got {type(entry).__name__}")
        info = dict(entry)
        for name in _BOP_LENGTH_KEYS:
            if name in info:
                value = info[name]
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                    raise ValueError(f"{where} {name} must be a finite number in mm, got {value!r}")
                info[name] = float(value) * M_PER_MM
        info.update(scale_symmetries(info, M_PER_MM, where))
        # Checked after scaling: the plausibility bound on translations is in metres.
        _parse_symmetries(info, source=where)
        out[obj_id] = info
    return out


def scale_symmetries(info: Mapping[str, Any], scale: float, where: str) -> dict[str, list]:
    """The BOP-form symmetries of ``info`` with their lengths in metres (file unit x ``scale``).

    Every discrete ``[R | t]`` has its ``t`` scaled (returned as a 16-number row-major list) and
    every continuous symmetry its ``offset`` (its other keys are kept). Only the keys ``info``
    has are returned. The one reader of symmetries in a file unit: ``load_models_info`` (BOP mm)
    and :func:`uni6d.synth.objects.load_object_folder` (the folder's unit) both call it;
    :func:`symmetry_transformations` then checks the values in metres.

    Args:
        info: a mapping with optional ``symmetries_discrete`` / ``symmetries_continuous``.
        scale: metres per file unit (``M_PER_MM`` for BOP files).
        where: names the entry in errors (``"models_info.json object 3"``, a file stem).
    """
    out: dict[str, list] = {}
    for key, scaled in (("symmetries_discrete", _scaled_discrete), ("symmetries_continuous", _scaled_continuous)):
        if key not in info:
            continue
        syms = info[key]
        if not isinstance(syms, (list, tuple)):
            raise ValueError(f"{where} {key} must be a list, got {type(syms).__name__}")
        out[key] = [scaled(sym, scale, f"{where} {key}[{k}]") for k, sym in enumerate(syms)]
    return out


def _scaled_discrete(sym: Any, scale: float, name: str) -> list[float]:
    T = _as_float_array(sym, name)
    if T.size != 16:
        raise ValueError(f"{name} must hold 16 numbers (a row-major 4x4 [R|t]), got {T.size}")
    T = T.reshape(4, 4).copy()
    T[:3, 3] *= scale
    return T.reshape(16).tolist()


def _scaled_continuous(sym: Any, scale: float, name: str) -> dict[str, Any]:
    if not isinstance(sym, Mapping) or "axis" not in sym:
        raise ValueError(f"{name} must be an object with 'axis' and 'offset', got {sym!r}")
    offset = _as_float_array(sym.get("offset", (0.0, 0.0, 0.0)), f"{name} offset")
    return {**sym, "offset": (offset * scale).tolist()}


def load_bop_models(
    models_dir: str | Path,
    obj_ids: Iterable[int] | None = None,
    n_points: int = 1000,
    seed: int = 0,
) -> dict[int, ObjectModel]:
    """Read the BOP models of a dataset: ``obj_XXXXXX.ply`` (mm) + ``models_info.json`` (mm).

    The diameter is the one in ``models_info.json`` (the value the BOP evaluation thresholds
    use); it is computed from the vertices only where the file has none.

    Args:
        models_dir: Folder holding ``models_info.json`` and the PLY files.
        obj_ids: Objects to load; all those in ``models_info.json`` when None.
        n_points: Surface points sampled per object (``ObjectModel.points``).
        seed: Seed of the point sampling (the same for every object).

    Returns:
        {obj_id: ObjectModel} in metres, sorted by id.
    """
    models_dir = Path(models_dir)
    info_path = models_dir / "models_info.json"
    infos = load_models_info(info_path)
    if obj_ids is None:
        ids = sorted(infos)
    else:
        ids = sorted({int(i) for i in obj_ids})
        missing = [i for i in ids if i not in infos]
        if missing:
            raise ValueError(f"{info_path} has no entry for obj_ids {missing}; it lists {sorted(infos)}")

    models: dict[int, ObjectModel] = {}
    for obj_id in ids:
        info = infos[obj_id]
        ply = models_dir / f"obj_{obj_id:06d}.ply"
        if not ply.is_file():
            raise FileNotFoundError(f"model file for obj_id {obj_id} not found: {ply}")
        vertices, faces = load_mesh(ply, unit="mm")
        models[obj_id] = ObjectModel.from_mesh(
            obj_id,
            f"obj_{obj_id:06d}",
            vertices,
            faces,
            n_points=n_points,
            seed=seed,
            diameter=info.get("diameter"),
            symmetries_discrete=info.get("symmetries_discrete", []),
            symmetries_continuous=info.get("symmetries_continuous", []),
        )
    return models


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------
def _check_faces(faces: Any, n_vertices: int, name: str) -> np.ndarray:
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"{name} must have shape (F, 3) (triangles), got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise TypeError(f"{name} must be integer vertex indices, got {faces.dtype}")
    if len(faces) and (faces.min() < 0 or faces.max() >= n_vertices):
        raise ValueError(f"{name} indices must be in [0, {n_vertices}), got range [{faces.min()}, {faces.max()}]")
    return faces.astype(np.int64, copy=False)


def _check_vector3(v: Any, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 3 finite numbers (m), got shape {v.shape}")
    return v


def _as_float_array(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr.reshape(-1)


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a
