"""One physically plausible tabletop scene: drop, settle, look, render (SPEC §6).

A scene is a static arrangement seen by many cameras (a BOP scene):

1. :class:`SceneAssets` holds the meshes: the annotated objects (:class:`SynthObject`), a pool
   of support planes (a subdivided grid with per-cell random colours: checker or noise) and a
   pool of unannotated distractor primitives (boxes, cylinders, spheres, capsules, cones of
   random size and colour). The pools are fixed by a seed, so every worker process builds the
   same ones and a scene depends only on its own seed.
2. :class:`SceneSimulator` (its own pybullet ``p.DIRECT`` client, separate from the
   renderer's) drops a random subset of the objects and some distractors, stacked above a
   disc of ``drop_radius_m`` with random orientations, onto the support, and steps until every
   body is slower than the settle thresholds (or the step budget is spent). Collision shapes
   are the convex hulls of the meshes (exact for resting on the plane, approximate between
   two concave objects), the inertial frame is the mesh's bounding-box centre.
3. :func:`sample_view` draws a camera on a hemisphere around the pile (distance, elevation,
   azimuth; look-at point = pile centre + jitter; small roll); :func:`sample_light` a light.
4. :func:`render_view` renders the frame: RGB, exact depth, and per annotated object its
   visible mask (the instance map of the whole scene, support and distractors occluding), its
   full mask and ``px_count_all`` (the object alone on an enlarged 3W x 3H canvas, so the part
   outside the image counts too, as BOP does). Objects with no visible pixel are dropped.

Frames. World: the support's top face is z = 0, +z up (against gravity), metres; a pose in
the world is ``x_world = R_m2w @ x_model + t_m2w``. Cameras: OpenCV, ``x_cam = R_w2c @ x_world
+ t_w2c``. pybullet's quaternions are (x, y, z, w); they never leave this module.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from uni6d.geometry import matrix_to_quaternion, mesh_face_normals, quaternion_to_matrix, random_rotations
from uni6d.geometry.checks import check_rng, is_int, is_real
from uni6d.render import Light, PybulletRenderer
from uni6d.synth.objects import SynthObject

if TYPE_CHECKING:
    from uni6d.synth.appearance import SceneLooks

__all__ = [
    "CameraConfig",
    "ViewConfig",
    "LightConfig",
    "SceneConfig",
    "PlacedMesh",
    "SceneLayout",
    "ViewInstance",
    "RenderedView",
    "SceneAssets",
    "SceneSimulator",
    "camera_matrix",
    "look_at",
    "sample_view",
    "sample_light",
    "render_view",
]

GRAVITY_M_S2 = 9.81

# Mesh ids of the unannotated meshes in a renderer (annotated objects use their obj_id >= 1);
# pool p (SceneAssets) shifts them by -p * _POOL_ID_STRIDE.
_SUPPORT_ID0 = -1000
_DISTRACTOR_ID0 = -2000
_POOL_ID_STRIDE = 10_000
_MAX_POOLS = 16

_DISTRACTOR_KINDS = ("box", "cylinder", "sphere", "capsule", "cone")
_DISTRACTOR_DENSITY_KG_M3 = 600.0

# The support is a static box this thick (its top face at z = 0).
_SUPPORT_THICKNESS_M = 0.1

# Convex shapes rest this far above what they touch (Bullet's collision margin); the support's
# collision box is lowered by it so objects touch the visual plane (measured: 1.0 mm gap).
_CONTACT_MARGIN_M = 0.001

# A body whose centre of mass ends below this fell off the support; it is removed.
_FELL_OFF_Z_M = -0.02

# Velocities are checked every this many steps once min_steps are done.
_SETTLE_CHECK_EVERY = 10


# --------------------------------------------------------------------------------------
# configs
# --------------------------------------------------------------------------------------
def _error(owner: str, name: str, expected: str, value) -> ValueError:
    return ValueError(f"{owner}.{name} must be {expected}, got {value!r}")


def _range(owner: str, name: str, value, lo: float, hi: float = math.inf, integer: bool = False) -> tuple:
    """Validate a (min, max) pair within [lo, hi]; returns it as a tuple (YAML/JSON give lists)."""
    kind = "ints" if integer else "numbers"
    try:
        a, b = value
    except (TypeError, ValueError):
        raise _error(owner, name, f"two {kind} (min, max) in [{lo}, {hi}]", value) from None
    check = is_int if integer else is_real
    if not (check(a) and check(b) and lo <= a <= b <= hi):
        raise _error(owner, name, f"two {kind} (min, max) with {lo} <= min <= max <= {hi}", value)
    return (int(a), int(b)) if integer else (float(a), float(b))


def _number(owner: str, name: str, value, lo: float, hi: float = math.inf, open_lo: bool = False) -> None:
    ok = is_real(value) and math.isfinite(value) and (value > lo if open_lo else value >= lo) and value <= hi
    if not ok:
        bound = f"> {lo}" if open_lo else f">= {lo}"
        raise _error(owner, name, f"a finite number {bound}" + (f" and <= {hi}" if hi < math.inf else ""), value)


@dataclass(frozen=True)
class CameraConfig:
    """Intrinsics and image size, the same for every frame of a dataset (BOP ``camera.json``).

    The principal point is the image centre, ``((W - 1) / 2, (H - 1) / 2)`` (pixel centres at
    integer coordinates).

    Attributes:
        width, height: image size, pixels.
        fx, fy: focal lengths, pixels.
    """

    width: int = 320
    height: int = 240
    fx: float = 280.0
    fy: float = 280.0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if not (is_int(value) and 8 <= value <= 8192):
                raise _error("CameraConfig", name, "an int in [8, 8192] (pixels)", value)
        for name in ("fx", "fy"):
            _number("CameraConfig", name, getattr(self, name), 0.0, open_lo=True)


@dataclass(frozen=True)
class ViewConfig:
    """Where the cameras of a split look from (a hemisphere around the pile).

    Attributes:
        distance_m: (min, max) eye-to-look-at distance, metres, uniform.
        elevation_rad: (min, max) angle of the eye above the support plane, uniform, in
            (0, pi/2).
        look_at_jitter_m: the look-at point is the pile centre plus a uniform offset in
            [-jitter, jitter] per axis, metres.
        roll_rad: camera roll about its optical axis, uniform in [-roll, roll].
    """

    distance_m: tuple[float, float] = (0.45, 0.85)
    elevation_rad: tuple[float, float] = (math.radians(25.0), math.radians(80.0))
    look_at_jitter_m: float = 0.04
    roll_rad: float = math.radians(5.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "distance_m", _range("ViewConfig", "distance_m", self.distance_m, 0.06, 5.0))
        elevation = _range("ViewConfig", "elevation_rad", self.elevation_rad, 1e-3, math.radians(89.0))
        object.__setattr__(self, "elevation_rad", elevation)
        _number("ViewConfig", "look_at_jitter_m", self.look_at_jitter_m, 0.0, 1.0)
        _number("ViewConfig", "roll_rad", self.roll_rad, 0.0, math.pi)


@dataclass(frozen=True)
class LightConfig:
    """Random directional light per frame (fixed to the camera, see :class:`uni6d.render.Light`).

    Attributes:
        max_angle_rad: the direction towards the light is within this angle of the camera's
            -z axis (the headlight), uniform in angle and azimuth.
        ambient, diffuse, specular: (min, max) of the Phong coefficients, uniform.
        tint: each colour channel is ``1 - tint * U(0, 1)``, then scaled so the largest is 1.
        temperature_shift: a colour temperature, after the tint: red times ``1 + s``, blue
            times ``1 - s``, s uniform in [-shift, shift] (warm or cool light), then scaled so
            the largest channel is 1, [0, 1); 0 = off (no draw).
    """

    max_angle_rad: float = math.radians(60.0)
    ambient: tuple[float, float] = (0.35, 0.65)
    diffuse: tuple[float, float] = (0.3, 0.6)
    specular: tuple[float, float] = (0.0, 0.15)
    tint: float = 0.25
    temperature_shift: float = 0.0

    def __post_init__(self) -> None:
        _number("LightConfig", "max_angle_rad", self.max_angle_rad, 0.0, math.radians(89.0))
        _number("LightConfig", "temperature_shift", self.temperature_shift, 0.0, 0.99)
        for name in ("ambient", "diffuse", "specular"):
            object.__setattr__(self, name, _range("LightConfig", name, getattr(self, name), 0.0, 4.0))
        _number("LightConfig", "tint", self.tint, 0.0, 1.0)


@dataclass(frozen=True)
class SceneConfig:
    """What is dropped where, the support, and the physics.

    Attributes:
        n_objects: (min, max) annotated objects per scene, uniform; distinct objects drawn from
            the object set (capped at its size).
        n_distractors: (min, max) unannotated primitives per scene, uniform (with repetition
            from the pool).
        drop_radius_m: bodies start above a uniform point of this disc around the origin.
        drop_gap_m: vertical gap between the bounding spheres of the stacked starting bodies.
        support_size_m: side of the square support, metres.
        support_cells: grid cells along a side of the support (per-cell colours give texture).
        support_variants: support colourings in the pool.
        distractor_variants: primitives in the distractor pool.
        distractor_size_m: (min, max) largest extent of a distractor, metres.
        friction: lateral friction coefficient of every body and the support.
        restitution: bounciness of every body and the support, [0, 1].
        rolling_friction: rolling and spinning friction (stops cans and rings rolling away).
        time_step_s: physics step, seconds.
        min_steps, max_steps: steps always taken / the budget; settled means every body moves
            slower than ``settle_speed_m_s`` and turns slower than ``settle_angular_rad_s``.
    """

    n_objects: tuple[int, int] = (4, 7)
    n_distractors: tuple[int, int] = (1, 4)
    drop_radius_m: float = 0.06
    drop_gap_m: float = 0.0
    support_size_m: float = 1.6
    support_cells: int = 32
    support_variants: int = 12
    distractor_variants: int = 24
    distractor_size_m: tuple[float, float] = (0.03, 0.10)
    friction: float = 1.0
    restitution: float = 0.0
    rolling_friction: float = 0.02
    time_step_s: float = 1.0 / 240.0
    min_steps: int = 120
    max_steps: int = 1200
    settle_speed_m_s: float = 0.005
    settle_angular_rad_s: float = 0.05

    def __post_init__(self) -> None:
        own = "SceneConfig"
        object.__setattr__(self, "n_objects", _range(own, "n_objects", self.n_objects, 1, 64, integer=True))
        object.__setattr__(self, "n_distractors", _range(own, "n_distractors", self.n_distractors, 0, 64, integer=True))
        _number(own, "drop_radius_m", self.drop_radius_m, 0.0, 2.0)
        _number(own, "drop_gap_m", self.drop_gap_m, 0.0, 1.0)
        _number(own, "support_size_m", self.support_size_m, 0.0, 20.0, open_lo=True)
        for name, hi in (("support_cells", 512), ("support_variants", 1024), ("distractor_variants", 1024)):
            value = getattr(self, name)
            if not (is_int(value) and 1 <= value <= hi):
                raise _error(own, name, f"an int in [1, {hi}]", value)
        object.__setattr__(
            self, "distractor_size_m", _range(own, "distractor_size_m", self.distractor_size_m, 1e-3, 2.0)
        )
        _number(own, "friction", self.friction, 0.0, 10.0)
        _number(own, "restitution", self.restitution, 0.0, 1.0)
        _number(own, "rolling_friction", self.rolling_friction, 0.0, 1.0)
        _number(own, "time_step_s", self.time_step_s, 0.0, 0.1, open_lo=True)
        for name in ("min_steps", "max_steps"):
            value = getattr(self, name)
            if not (is_int(value) and value >= 0):
                raise _error(own, name, "an int >= 0", value)
        if self.max_steps < self.min_steps:
            raise _error(own, "max_steps", f"an int >= min_steps = {self.min_steps}", self.max_steps)
        _number(own, "settle_speed_m_s", self.settle_speed_m_s, 0.0, open_lo=True)
        _number(own, "settle_angular_rad_s", self.settle_angular_rad_s, 0.0, open_lo=True)


# --------------------------------------------------------------------------------------
# records
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlacedMesh:
    """A registered mesh posed in the world: ``x_world = R_m2w @ x_model + t_m2w``.

    Attributes:
        mesh_id: renderer mesh id (the obj_id for annotated objects, negative for the rest).
        R_m2w: (3, 3) float64 rotation. t_m2w: (3,) float64 metres.
    """

    mesh_id: int
    R_m2w: np.ndarray
    t_m2w: np.ndarray


@dataclass(frozen=True)
class SceneLayout:
    """A settled arrangement, world frame (support top at z = 0).

    Attributes:
        objects: the annotated objects (mesh_id = obj_id), in drop order.
        distractors: the unannotated primitives.
        support: the support plane.
        centre_m: (3,) mean centre of mass of the objects, metres (what the cameras look at).
        steps: physics steps taken. settled: whether the settle thresholds were met.
    """

    objects: tuple[PlacedMesh, ...]
    distractors: tuple[PlacedMesh, ...]
    support: PlacedMesh
    centre_m: np.ndarray
    steps: int
    settled: bool


@dataclass(frozen=True)
class ViewInstance:
    """One annotated object seen in a frame.

    Attributes:
        obj_id: object id.
        R_m2c: (3, 3) float64 model -> camera rotation. t_m2c: (3,) float64 metres.
        mask_visib: (H, W) bool visible pixels (others, support and distractors occlude).
        mask_full: (H, W) bool silhouette of the object alone, inside the image.
        px_count_all: pixels of the whole silhouette, also outside the image (3W x 3H canvas).
        bbox_obj: BOP ``[x, y, w, h]`` of the whole silhouette, image pixels (may reach
            outside the image; w = last - first column).
    """

    obj_id: int
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    mask_visib: np.ndarray
    mask_full: np.ndarray
    px_count_all: int
    bbox_obj: tuple[int, int, int, int]


@dataclass(frozen=True)
class RenderedView:
    """One rendered frame, clean (exact depth).

    Attributes:
        rgb: (H, W, 3) uint8; pixels that show nothing get a random background gradient.
        depth_m: (H, W) float32 metres, 0 where nothing is hit.
        instances: the objects with at least one visible pixel, in layout order.
        n_hidden: objects of the layout dropped because no pixel of theirs is visible.
        depth_dropout: (H, W) bool pixels whose depth a sensor would lose to a highlight
            (:mod:`uni6d.synth.appearance`), or None when no looks were applied; ``depth_m``
            itself stays exact.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    instances: tuple[ViewInstance, ...]
    n_hidden: int
    depth_dropout: np.ndarray | None = None


# --------------------------------------------------------------------------------------
# assets
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Asset:
    mesh_id: int
    vertices: np.ndarray  # (N, 3) m, model frame
    faces: np.ndarray  # (F, 3) int64, counter-clockwise from outside
    colors: np.ndarray  # (N, 3) uint8
    mass_kg: float
    centre: np.ndarray  # (3,) m, inertial frame origin (bounding-box centre)
    radius_m: float  # bounding sphere radius about ``centre``
    hull: np.ndarray  # (M, 3) m, points whose convex hull is the collision shape


def _make_asset(mesh_id: int, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, mass_kg: float) -> _Asset:
    vertices = np.asarray(vertices, dtype=np.float64)
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    hull = vertices
    if len(vertices) > 8:
        from scipy.spatial import ConvexHull, QhullError

        try:
            hull = vertices[ConvexHull(vertices).vertices]
        except QhullError:  # flat: the points themselves
            hull = vertices
    return _Asset(
        mesh_id=int(mesh_id),
        vertices=vertices,
        faces=np.asarray(faces, dtype=np.int64),
        colors=np.asarray(colors, dtype=np.uint8),
        mass_kg=float(mass_kg),
        centre=centre,
        radius_m=float(np.linalg.norm(vertices - centre, axis=1).max()),
        hull=hull,
    )


def _support_mesh(size_m: float, cells: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A square grid at z = 0 facing +z, one colour per cell (own corners), checker or noise."""
    edges = np.linspace(-size_m / 2, size_m / 2, cells + 1)
    i, j = np.meshgrid(np.arange(cells), np.arange(cells), indexing="ij")
    i, j = i.ravel(), j.ravel()
    x0, x1, y0, y1 = edges[i], edges[i + 1], edges[j], edges[j + 1]
    z = np.zeros_like(x0)
    corners = np.stack(
        [np.stack([x0, y0, z], 1), np.stack([x1, y0, z], 1), np.stack([x1, y1, z], 1), np.stack([x0, y1, z], 1)], 1
    )  # (C, 4, 3), counter-clockwise seen from +z
    vertices = corners.reshape(-1, 3)
    base = 4 * np.arange(len(i))
    faces = np.concatenate([np.stack([base, base + 1, base + 2], 1), np.stack([base, base + 2, base + 3], 1)])
    a, b = rng.integers(30, 230, size=(2, 3))
    if rng.random() < 0.5:  # checker of two colours, squares of 1-4 cells
        period = int(rng.integers(1, 5))
        cell = np.where(((i // period + j // period) % 2 == 0)[:, None], a, b).astype(np.float64)
        cell += rng.normal(0.0, 8.0, size=cell.shape)
    else:  # random blend of two colours per cell
        w = rng.random(len(i))[:, None]
        cell = w * a + (1 - w) * b + rng.normal(0.0, 6.0, size=(len(i), 3))
    colors = np.repeat(np.clip(np.rint(cell), 0, 255).astype(np.uint8), 4, axis=0)
    return vertices, faces, colors


def _distractor_mesh(kind: str, size_m: float, rng: np.random.Generator):
    """A trimesh primitive of largest extent ``size_m``: (vertices, faces, volume m^3)."""
    import trimesh

    if kind == "box":
        extents = size_m * rng.uniform(0.3, 1.0, size=3)
        extents[int(rng.integers(3))] = size_m
        mesh = trimesh.creation.box(extents=extents)
    elif kind == "cylinder":
        radius = size_m / 2 * rng.uniform(0.3, 1.0)
        mesh = trimesh.creation.cylinder(radius=radius, height=size_m * rng.uniform(0.3, 1.0), sections=24)
    elif kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size_m / 2)
    elif kind == "capsule":
        radius = size_m / 2 * rng.uniform(0.25, 0.5)
        mesh = trimesh.creation.capsule(height=max(size_m - 2 * radius, 1e-3), radius=radius, count=[16, 8])
    else:  # cone
        mesh = trimesh.creation.cone(
            radius=size_m / 2 * rng.uniform(0.4, 1.0), height=size_m * rng.uniform(0.5, 1.0), sections=24
        )
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    vertices -= (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    return vertices, np.asarray(mesh.faces, dtype=np.int64), float(abs(mesh.volume))


class SceneAssets:
    """The meshes of a generator: objects, support pool, distractor pool.

    Args:
        objects: the annotated objects (distinct obj_ids >= 1).
        config: the scene config (pool sizes, support size, distractor sizes).
        seed: seed of the pools; the same seed gives the same pools in every process.
        pool: which pools: 0 is the clean scenes'; another number draws other supports and
            distractors (from its own seed stream, with their own mesh ids, so the pools of
            two domains can share one renderer), from its own ``config``.
    """

    def __init__(self, objects: Sequence[SynthObject], config: SceneConfig, seed: int, pool: int = 0) -> None:
        if not isinstance(config, SceneConfig):
            raise TypeError(f"config must be a SceneConfig, got {type(config).__name__}")
        if isinstance(objects, (str, bytes)) or not isinstance(objects, Sequence) or not objects:
            raise ValueError("objects must be a non-empty sequence of SynthObject")
        for k, obj in enumerate(objects):
            if not isinstance(obj, SynthObject):
                raise TypeError(f"objects[{k}] must be a SynthObject, got {type(obj).__name__}")
        ids = [int(o.obj_id) for o in objects]
        if len(set(ids)) != len(ids):
            raise ValueError(f"objects must have distinct obj_ids, got {ids}")
        if not is_int(seed):
            raise TypeError(f"seed must be an int, got {type(seed).__name__}")
        if not (is_int(pool) and 0 <= pool < _MAX_POOLS):
            raise ValueError(f"pool must be an int in [0, {_MAX_POOLS}), got {pool!r}")
        self.config = config
        self.pool = int(pool)
        offset = _POOL_ID_STRIDE * int(pool)
        self.objects: dict[int, _Asset] = {
            int(o.obj_id): _make_asset(o.obj_id, o.model.vertices, o.model.faces, o.vertex_colors, o.mass_kg)
            for o in objects
        }
        key = (0x5C3E,) if pool == 0 else (0x5C3E, int(pool))
        rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=key))
        self.supports: list[_Asset] = []
        for k in range(config.support_variants):
            v, f, c = _support_mesh(config.support_size_m, config.support_cells, rng)
            self.supports.append(_make_asset(_SUPPORT_ID0 - offset - k, v, f, c, 0.0))
        self.distractors: list[_Asset] = []
        lo, hi = config.distractor_size_m
        for k in range(config.distractor_variants):
            kind = _DISTRACTOR_KINDS[k % len(_DISTRACTOR_KINDS)]
            v, f, volume = _distractor_mesh(kind, float(rng.uniform(lo, hi)), rng)
            colour = rng.integers(0, 256, size=3)
            c = np.clip(colour + rng.normal(0.0, 10.0, size=(len(v), 3)), 0, 255).astype(np.uint8)
            self.distractors.append(
                _make_asset(_DISTRACTOR_ID0 - offset - k, v, f, c, volume * _DISTRACTOR_DENSITY_KG_M3)
            )
        self._by_id = {a.mesh_id: a for a in (*self.objects.values(), *self.supports, *self.distractors)}
        self._normals: dict[int, np.ndarray] | None = None

    def asset(self, mesh_id: int) -> _Asset:
        """The asset of a mesh id (object, support or distractor)."""
        return self._by_id[int(mesh_id)]

    def face_normals(self) -> dict[int, np.ndarray]:
        """Per mesh id, its (F, 3) unit model-frame face normals (computed once)."""
        if self._normals is None:
            self._normals = {i: mesh_face_normals(a.vertices, a.faces) for i, a in self._by_id.items()}
        return self._normals

    def register(self, renderer: PybulletRenderer) -> None:
        """Register every mesh (objects, supports, distractors) in ``renderer`` (once)."""
        for asset in self._by_id.values():
            if not renderer.has_mesh(asset.mesh_id):
                renderer.add_mesh(asset.mesh_id, asset.vertices, asset.faces, vertex_colors=asset.colors)


# --------------------------------------------------------------------------------------
# physics
# --------------------------------------------------------------------------------------
def _xyzw(R: np.ndarray) -> list[float]:
    w, x, y, z = (float(c) for c in matrix_to_quaternion(np.asarray(R, dtype=np.float64)))
    return [x, y, z, w]


def _matrix_from_xyzw(q: Sequence[float]) -> np.ndarray:
    x, y, z, w = q
    return np.asarray(quaternion_to_matrix(np.array([w, x, y, z], dtype=np.float64)), dtype=np.float64)


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class SceneSimulator:
    """Drops objects and distractors on the support and lets them settle (own pybullet client).

    Args:
        assets: the meshes.

    A fresh world is built for every :meth:`simulate` call (``resetSimulation``, deterministic
    overlapping pairs), so a layout depends only on the random generator given. Use as a
    context manager or call :meth:`close`; cannot be pickled (one per worker process).
    """

    def __init__(self, assets: SceneAssets) -> None:
        if not isinstance(assets, SceneAssets):
            raise TypeError(f"assets must be a SceneAssets, got {type(assets).__name__}")
        import pybullet  # imported here: it prints its build time on import

        self._p = pybullet
        self.assets = assets
        self._client = pybullet.connect(pybullet.DIRECT)
        if self._client < 0:
            raise RuntimeError("pybullet could not start a DIRECT physics client")

    def close(self) -> None:
        """Disconnect the physics client; idempotent."""
        client, self._client = getattr(self, "_client", -1), -1
        if client >= 0:
            try:
                self._p.disconnect(physicsClientId=client)
            except Exception:  # already gone at interpreter shutdown
                pass

    def __enter__(self) -> "SceneSimulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def __reduce__(self):
        raise TypeError("a SceneSimulator holds a pybullet client and cannot be pickled; create one per process")

    def simulate(self, rng: np.random.Generator) -> SceneLayout:
        """Draw a scene (objects, distractors, support), drop it and let it settle.

        Args:
            rng: the scene's random generator (everything random is drawn from it).

        Returns:
            The settled :class:`SceneLayout`, world frame.
        """
        check_rng(rng)
        if self._client < 0:
            raise RuntimeError("this SceneSimulator is closed")
        p, cid, cfg, assets = self._p, self._client, self.assets.config, self.assets

        # draw the scene
        obj_ids = sorted(assets.objects)
        lo, hi = cfg.n_objects
        n_obj = min(int(rng.integers(lo, hi + 1)), len(obj_ids))
        chosen = [assets.objects[obj_ids[k]] for k in rng.choice(len(obj_ids), size=n_obj, replace=False)]
        lo, hi = cfg.n_distractors
        n_dis = int(rng.integers(lo, hi + 1))
        distractors = [assets.distractors[int(k)] for k in rng.integers(0, len(assets.distractors), size=n_dis)]
        support = assets.supports[int(rng.integers(len(assets.supports)))]
        R_support = _rot_z(float(rng.uniform(0.0, 2.0 * math.pi)))
        bodies = chosen + distractors
        order = rng.permutation(len(bodies))  # drop order: objects and distractors mixed
        rotations = random_rotations(len(bodies), seed=rng) if bodies else np.zeros((0, 3, 3))
        xy = []
        for _ in bodies:
            r = cfg.drop_radius_m * math.sqrt(float(rng.uniform()))
            a = float(rng.uniform(0.0, 2.0 * math.pi))
            xy.append((r * math.cos(a), r * math.sin(a)))

        # build the world
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=cfg.time_step_s, deterministicOverlappingPairs=1, physicsClientId=cid)
        p.setGravity(0.0, 0.0, -GRAVITY_M_S2, physicsClientId=cid)
        half = cfg.support_size_m / 2
        plane = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=[half, half, _SUPPORT_THICKNESS_M / 2], physicsClientId=cid
        )
        ground = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=plane,
            basePosition=[0.0, 0.0, -_SUPPORT_THICKNESS_M / 2 - _CONTACT_MARGIN_M],
            baseOrientation=_xyzw(R_support),
            physicsClientId=cid,
        )
        self._set_dynamics(ground)
        uids: list[int] = [-1] * len(bodies)
        z = 0.0
        for rank, k in enumerate(order):
            asset = bodies[k]
            z += cfg.drop_gap_m + asset.radius_m
            shape = p.createCollisionShape(
                p.GEOM_MESH, vertices=(asset.hull - asset.centre).tolist(), physicsClientId=cid
            )
            uid = p.createMultiBody(
                baseMass=asset.mass_kg,
                baseCollisionShapeIndex=shape,
                basePosition=[xy[k][0], xy[k][1], z],
                baseOrientation=_xyzw(rotations[k]),
                physicsClientId=cid,
            )
            if uid < 0:
                raise RuntimeError(f"pybullet could not create the body of mesh_id {asset.mesh_id}")
            self._set_dynamics(uid)
            uids[k] = uid
            z += asset.radius_m

        # settle
        steps, settled = 0, not bodies
        while steps < cfg.max_steps and not settled:
            p.stepSimulation(physicsClientId=cid)
            steps += 1
            if steps >= cfg.min_steps and steps % _SETTLE_CHECK_EVERY == 0:
                settled = all(self._at_rest(uid) for uid in uids)

        # read back: pybullet poses the centre of mass (inertial frame at asset.centre)
        placed_objects, placed_distractors = [], []
        for k, asset in enumerate(bodies):
            pos, orn = p.getBasePositionAndOrientation(uids[k], physicsClientId=cid)
            if pos[2] < _FELL_OFF_Z_M:
                continue
            R = _matrix_from_xyzw(orn)
            t = np.asarray(pos, dtype=np.float64) - R @ asset.centre
            placed = PlacedMesh(asset.mesh_id, R, t)
            (placed_objects if k < len(chosen) else placed_distractors).append(placed)
        if placed_objects:
            centre = np.mean([pm.t_m2w + pm.R_m2w @ assets.asset(pm.mesh_id).centre for pm in placed_objects], axis=0)
        else:
            centre = np.zeros(3)
        return SceneLayout(
            objects=tuple(placed_objects),
            distractors=tuple(placed_distractors),
            support=PlacedMesh(support.mesh_id, R_support, np.zeros(3)),
            centre_m=centre,
            steps=steps,
            settled=bool(settled),
        )

    def _set_dynamics(self, uid: int) -> None:
        cfg = self.assets.config
        self._p.changeDynamics(
            uid,
            -1,
            lateralFriction=cfg.friction,
            restitution=cfg.restitution,
            rollingFriction=cfg.rolling_friction,
            spinningFriction=cfg.rolling_friction,
            physicsClientId=self._client,
        )

    def _at_rest(self, uid: int) -> bool:
        cfg = self.assets.config
        v, w = self._p.getBaseVelocity(uid, physicsClientId=self._client)
        return math.hypot(*v) < cfg.settle_speed_m_s and math.hypot(*w) < cfg.settle_angular_rad_s


# --------------------------------------------------------------------------------------
# cameras and lights
# --------------------------------------------------------------------------------------
def camera_matrix(camera: CameraConfig) -> np.ndarray:
    """The (3, 3) float64 K of ``camera``: principal point at ((W - 1) / 2, (H - 1) / 2)."""
    if not isinstance(camera, CameraConfig):
        raise TypeError(f"camera must be a CameraConfig, got {type(camera).__name__}")
    return np.array(
        [[camera.fx, 0.0, (camera.width - 1) / 2], [0.0, camera.fy, (camera.height - 1) / 2], [0.0, 0.0, 1.0]]
    )


def look_at(eye_m: np.ndarray, target_m: np.ndarray, roll_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """World -> camera pose of an OpenCV camera at ``eye_m`` looking at ``target_m``, z up.

    Image rows point down the world's +z (y down), then the camera rolls by ``roll_rad``
    about its optical axis.

    Args:
        eye_m, target_m: (3,) world frame, metres, distinct.
        roll_rad: roll about the optical axis.

    Returns:
        R_w2c (3, 3) float64, t_w2c (3,) float64 metres.
    """
    eye = np.asarray(eye_m, dtype=np.float64).reshape(-1)
    target = np.asarray(target_m, dtype=np.float64).reshape(-1)
    if eye.shape != (3,) or target.shape != (3,) or not (np.all(np.isfinite(eye)) and np.all(np.isfinite(target))):
        raise ValueError(f"eye_m and target_m must be finite (3,) points, got {eye_m!r} and {target_m!r}")
    forward = target - eye
    norm = np.linalg.norm(forward)
    if norm < 1e-9:
        raise ValueError("eye_m and target_m must differ")
    forward /= norm
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:  # looking straight down or up: any right axis
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R_w2c = np.stack([right, down, forward])  # rows: camera axes in world coordinates
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    R_w2c = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_w2c
    return R_w2c, -R_w2c @ eye


def sample_view(rng: np.random.Generator, centre_m: np.ndarray, view: ViewConfig) -> tuple[np.ndarray, np.ndarray]:
    """A random camera on the hemisphere around ``centre_m`` (see :class:`ViewConfig`).

    Returns:
        R_w2c (3, 3) float64, t_w2c (3,) float64 metres.
    """
    check_rng(rng)
    if not isinstance(view, ViewConfig):
        raise TypeError(f"view must be a ViewConfig, got {type(view).__name__}")
    distance = float(rng.uniform(*view.distance_m))
    elevation = float(rng.uniform(*view.elevation_rad))
    azimuth = float(rng.uniform(0.0, 2.0 * math.pi))
    target = np.asarray(centre_m, dtype=np.float64) + rng.uniform(-1.0, 1.0, size=3) * view.look_at_jitter_m
    direction = np.array(
        [math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)]
    )
    roll = float(rng.uniform(-view.roll_rad, view.roll_rad))
    return look_at(target + distance * direction, target, roll)


def sample_light(rng: np.random.Generator, config: LightConfig) -> Light:
    """A random :class:`uni6d.render.Light` (see :class:`LightConfig`)."""
    check_rng(rng)
    if not isinstance(config, LightConfig):
        raise TypeError(f"config must be a LightConfig, got {type(config).__name__}")
    angle = float(rng.uniform(0.0, config.max_angle_rad))
    azimuth = float(rng.uniform(0.0, 2.0 * math.pi))
    direction = (math.sin(angle) * math.cos(azimuth), math.sin(angle) * math.sin(azimuth), -math.cos(angle))
    colour = 1.0 - config.tint * rng.uniform(0.0, 1.0, size=3)
    if config.temperature_shift > 0:
        shift = float(rng.uniform(-config.temperature_shift, config.temperature_shift))
        colour = colour * np.array([1.0 + shift, 1.0, 1.0 - shift])
    colour = colour / colour.max()
    return Light(
        direction=direction,
        color=tuple(float(c) for c in colour),
        ambient=float(rng.uniform(*config.ambient)),
        diffuse=float(rng.uniform(*config.diffuse)),
        specular=float(rng.uniform(*config.specular)),
    )


# --------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------
def _background(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A vertical gradient between two random colours with mild pixel noise, (H, W, 3) uint8."""
    top, bottom = rng.uniform(20.0, 235.0, size=(2, 3))
    w = np.linspace(0.0, 1.0, height)[:, None, None]
    image = (1 - w) * top + w * bottom + rng.normal(0.0, 3.0, size=(height, width, 3))
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def _bop_box(mask: np.ndarray, dx: int = 0, dy: int = 0) -> tuple[int, int, int, int]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return (-1, -1, -1, -1)
    return (int(cols[0]) - dx, int(rows[0]) - dy, int(cols[-1] - cols[0]), int(rows[-1] - rows[0]))


def render_view(
    renderer: PybulletRenderer,
    layout: SceneLayout,
    K: np.ndarray,
    width: int,
    height: int,
    R_w2c: np.ndarray,
    t_w2c: np.ndarray,
    light: Light,
    rng: np.random.Generator,
    looks: "SceneLooks | None" = None,
) -> RenderedView:
    """Render one frame of a layout with its annotations (module docstring, step 4).

    Args:
        renderer: a renderer holding the layout's meshes (:meth:`SceneAssets.register`).
        layout: the settled scene.
        K: (3, 3) intrinsics, pixels. width, height: image size, pixels.
        R_w2c: (3, 3) world -> camera rotation. t_w2c: (3,) metres.
        light: the frame's light.
        rng: draws the background colours (then the looks' shadow and dropouts).
        looks: the scene's materials and the view's cast shadows
            (:class:`uni6d.synth.appearance.SceneLooks`), applied to the render before the
            background is filled; None (or an inactive config) renders as before.

    Returns:
        The clean :class:`RenderedView`.
    """
    if not isinstance(layout, SceneLayout):
        raise TypeError(f"layout must be a SceneLayout, got {type(layout).__name__}")
    check_rng(rng)
    R_w2c = np.asarray(R_w2c, dtype=np.float64)
    t_w2c = np.asarray(t_w2c, dtype=np.float64).reshape(-1)
    if R_w2c.shape != (3, 3) or t_w2c.shape != (3,):
        raise ValueError(f"R_w2c must be (3, 3) and t_w2c (3,), got {R_w2c.shape} and {t_w2c.shape}")

    def to_camera(pm: PlacedMesh) -> tuple[int, np.ndarray, np.ndarray]:
        return pm.mesh_id, R_w2c @ pm.R_m2w, R_w2c @ pm.t_m2w + t_w2c

    annotated = [to_camera(pm) for pm in layout.objects]
    scene = annotated + [to_camera(pm) for pm in layout.distractors] + [to_camera(layout.support)]
    styled = looks is not None and looks.config.active
    out = renderer.render(K, width, height, scene, rgb=True, face_ids=styled, light=light)
    rgb = out.rgb.copy()
    nothing = out.instance < 0
    if nothing.any():
        rgb[nothing] = _background(rng, height, width)[nothing]
    dropout = None
    if styled:
        from uni6d.synth.appearance import apply_looks

        styled_rgb, dropout = apply_looks(
            out.rgb,
            out.depth_m,
            out.instance,
            out.face,
            scene,
            looks.looks,
            looks.normals_of,
            K,
            light,
            rng,
            looks.config,
        )
        rgb = np.where(nothing[..., None], rgb, styled_rgb)

    # every object alone on a canvas three times the image, the image in its middle
    K_big = np.array(K, dtype=np.float64, copy=True)
    K_big[0, 2] += width
    K_big[1, 2] += height
    instances = []
    hidden = 0
    for i, (obj_id, R, t) in enumerate(annotated):
        visib = out.instance == i
        if not visib.any():
            hidden += 1
            continue
        alone = renderer.render(K_big, 3 * width, 3 * height, [(obj_id, R, t)]).instance >= 0
        full = alone[height : 2 * height, width : 2 * width]
        # the same rasteriser places the same pixels; the AND only guards against rounding
        visib &= full
        if not visib.any():
            hidden += 1
            continue
        instances.append(
            ViewInstance(
                obj_id=int(obj_id),
                R_m2c=R,
                t_m2c=t,
                mask_visib=visib,
                mask_full=full,
                px_count_all=int(alone.sum()),
                bbox_obj=_bop_box(alone, width, height),
            )
        )
    return RenderedView(
        rgb=rgb, depth_m=out.depth_m, instances=tuple(instances), n_hidden=hidden, depth_dropout=dropout
    )
