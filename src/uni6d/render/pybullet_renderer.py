"""CPU mesh renderer on pybullet's TinyRenderer (``p.DIRECT``), set up as the reference data was.

Camera model (``shared/reference/MANIFEST.md``, "Rendering"; checked there against an exact ray
cast through the OpenCV pixel centres: mask IoU 1.0, depth error < 1e-6 m):

- The pybullet world frame *is* the OpenCV camera frame, so an object is placed at
  ``(R_m2c, t_m2c)`` directly and the view matrix is ``diag(1, -1, -1, 1)`` (OpenCV -> OpenGL
  eye frame: y up, looking down -z).
- The projection comes from K. TinyRenderer samples at integer window coordinates and flips
  rows, so the principal-point terms are ``1 - 2 cx / W`` and ``2 (cy + 1) / H - 1``: a pixel
  (u, v) is covered when the ray through its centre (u, v) hits the mesh (no anti-aliasing, one
  sample per pixel, so silhouettes are aliased exactly like a ray cast).
- Depth is linearised from the z-buffer: ``Z = far near / (far - (far - near) z)``; near 0.05 m
  and far 6.0 m by default. Surfaces nearer than ``near_m`` or beyond ``far_m`` are clipped; the
  float32 z-buffer gives Z to ~3e-7 m at 0.5 m and ~5e-6 m at 2 m.
- Back faces are culled (faces must be counter-clockwise seen from outside); register a mesh
  with ``double_sided=True`` when its winding is not consistent.

Appearance. TinyRenderer has no per-vertex colours, so every mesh gets a texture atlas with one
texel per face and every face's three corners point at the centre of its texel: the mesh is
flat-shaded with the face colour (the mean of its corners' ``vertex_colors``; uniform grey when
none are given). A second atlas encodes the face index in 24 bits (r + 256 g + 65536 b);
rendered with ambient light only, it gives the exact face hit by each pixel (``face_ids=True``).

Speed. The image is rendered only inside the box of the objects' projected convex hulls (K's
principal point shifted by the box origin, an integer shift, so the result is the same pixels;
depth agrees to float32 rounding) and pasted into the full-size output. Bodies are pooled per
mesh and hidden (alpha 0) when unused, because creating a body copies its mesh (~12 ms for 80k
faces). A mesh whose unshared corners exceed pybullet's shared-memory limit (131072 vertices)
goes through a temporary OBJ file instead of memory.

Each renderer owns its own pybullet physics client, so several can coexist in one process; a
renderer cannot be pickled (create one per data-loader worker).
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from uni6d.geometry.checks import check_int, check_integer, check_intrinsics, check_point_set, check_positive_int
from uni6d.geometry.normals import mesh_face_normals
from uni6d.render import Light, RenderObject, RenderOutput

__all__ = ["NEAR_M", "FAR_M", "PybulletRenderer"]

NEAR_M: float = 0.05
FAR_M: float = 6.0

# pybullet's shared-memory limit for in-memory meshes (B3_MAX_NUM_VERTICES, Linux/Windows).
_MAX_INLINE_VERTICES = 131072

# 24-bit face ids in an 8-bit RGB atlas.
_MAX_FACES = 1 << 24

_DEFAULT_GREY = (178, 178, 178)

# OpenCV camera frame -> OpenGL eye frame (y up, looking down -z); symmetric, so the
# column-major list pybullet wants is the same as the row-major one.
_VIEW_MATRIX = tuple(float(x) for x in np.diag([1.0, -1.0, -1.0, 1.0]).reshape(-1))

# Light for the face-id pass: colour = texel exactly (no diffuse or specular shading).
_ALBEDO_LIGHT = Light(ambient=1.0, diffuse=0.0, specular=0.0)

# Tilt (radians) of a light direction that lies on the z axis; see _light_direction.
_LIGHT_AXIS_NUDGE = 1e-3

# A rotation whose R^T R deviates from I by more than this is not a rotation (pybullet takes
# a quaternion, which would silently re-orthonormalise it).
_ROTATION_TOLERANCE = 1e-4

# Hull vertices nearer than this factor of near_m make the window fall back to the full image
# (the hull's projection bounds the mesh's only when the whole hull lies in front).
_NEAR_SAFETY = 1.001


@dataclass
class _Mesh:
    shape_id: int
    color_texture: int
    face_texture: int
    n_faces: int
    hull_points: np.ndarray  # (M, 3) m, model frame: vertices of the convex hull
    bodies: list["_Body"] = field(default_factory=list)


@dataclass
class _Body:
    uid: int
    visible: bool = True
    texture: int = -1


class PybulletRenderer:
    """Renders registered meshes with pybullet's TinyRenderer (CPU, ``p.DIRECT``).

    Args:
        near_m, far_m: clipping planes in metres (MANIFEST: 0.05 and 6.0).
        crop_to_objects: render only the box of the objects' projections (same pixels, much
            faster for small objects); False renders the full image every time.
        max_inline_vertices: meshes needing more unshared corners than this are loaded from a
            temporary OBJ file (pybullet's in-memory limit is 131072).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        near_m: float = NEAR_M,
        far_m: float = FAR_M,
        crop_to_objects: bool = True,
        max_inline_vertices: int = _MAX_INLINE_VERTICES,
    ) -> None:
        if not (math.isfinite(near_m) and math.isfinite(far_m) and 0 < near_m < far_m):
            raise ValueError(f"need 0 < near_m < far_m (metres), got near_m={near_m!r}, far_m={far_m!r}")
        check_int(max_inline_vertices, "max_inline_vertices", 3, numpy_ints=False)
        import pybullet  # imported here: it prints its build time on import

        self._p = pybullet
        self.near_m = float(near_m)
        self.far_m = float(far_m)
        self.crop_to_objects = bool(crop_to_objects)
        self._max_inline_vertices = max_inline_vertices
        self._meshes: dict[int, _Mesh] = {}
        self._client = pybullet.connect(pybullet.DIRECT)
        if self._client < 0:
            raise RuntimeError("pybullet could not start a DIRECT physics client")

    # ----------------------------------------------------------------------------------
    # lifetime
    # ----------------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the physics client; idempotent."""
        client, self._client = getattr(self, "_client", -1), -1
        if client >= 0:
            try:
                self._p.disconnect(physicsClientId=client)
            except Exception:  # already gone (interpreter shutdown); nothing left to free
                pass
        self._meshes = {}

    def __enter__(self) -> "PybulletRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # at interpreter shutdown modules may already be torn down
            pass

    def __reduce__(self):
        raise TypeError("a PybulletRenderer holds a pybullet client and cannot be pickled; create one per process")

    def _cid(self) -> int:
        if self._client < 0:
            raise RuntimeError("this PybulletRenderer is closed")
        return self._client

    # ----------------------------------------------------------------------------------
    # meshes
    # ----------------------------------------------------------------------------------
    def has_mesh(self, mesh_id: int) -> bool:
        """Whether ``mesh_id`` is registered."""
        return int(mesh_id) in self._meshes

    @property
    def mesh_ids(self) -> tuple[int, ...]:
        """The registered mesh ids, sorted."""
        return tuple(sorted(self._meshes))

    def add_mesh(
        self,
        mesh_id: int,
        vertices: np.ndarray,
        faces: np.ndarray,
        vertex_colors: np.ndarray | None = None,
        double_sided: bool = False,
    ) -> None:
        """Register a triangle mesh once; it is then posed by ``mesh_id`` in every call.

        Args:
            mesh_id: any int, unique within this renderer (e.g. the dataset's obj_id).
            vertices: (N, 3) float metres, model frame.
            faces: (F, 3) int vertex indices, counter-clockwise seen from outside.
            vertex_colors: (N, 3) uint8 RGB, or None for uniform grey. Faces are flat-shaded
                with the mean of their corners' colours.
            double_sided: also render back faces (for meshes with inconsistent winding).
        """
        cid = self._cid()
        mesh_id = check_integer(mesh_id, "mesh_id")
        if mesh_id in self._meshes:
            raise ValueError(f"mesh_id {mesh_id} is already registered; use a new id for a different mesh")
        vertices = check_point_set(vertices, "vertices")
        faces = _check_faces(faces, len(vertices))
        colors = _check_vertex_colors(vertex_colors, len(vertices))
        n_faces = len(faces)

        # Atlas layout: face i -> texel (i // side, i % side); TinyRenderer samples row
        # (1 - v) * side, so v counts from the bottom.
        side = max(1, math.ceil(math.sqrt(n_faces)))
        index = np.arange(n_faces)
        rows, cols = index // side, index % side
        face_uv = np.stack([(cols + 0.5) / side, 1.0 - (rows + 0.5) / side], axis=1)
        face_ids = np.zeros((side, side, 3), np.uint8)
        face_ids[rows, cols] = np.stack([index & 255, (index >> 8) & 255, (index >> 16) & 255], axis=1)
        if colors is None:
            color_atlas = np.array([[_DEFAULT_GREY]], np.uint8)  # 1x1: any uv samples it
        else:
            color_atlas = np.zeros((side, side, 3), np.uint8)
            color_atlas[rows, cols] = np.rint(colors[faces].astype(np.float64).mean(axis=1)).astype(np.uint8)

        tri = vertices[faces]  # (F, 3, 3)
        normals = mesh_face_normals(vertices, faces)

        # pybullet reads textures and OBJ files from disk, into memory, when they are loaded: the
        # files live only as long as this call, so no folder is left behind by a process that ends
        # without close() (a DataLoader worker, a kill)
        with tempfile.TemporaryDirectory(prefix="uni6d_render_") as folder:
            n_corners = 3 * n_faces * (2 if double_sided else 1)
            if n_corners <= self._max_inline_vertices:
                shape_id = self._inline_shape(tri, face_uv, normals, double_sided, cid)
            else:
                shape_id = self._obj_shape(vertices, faces, face_uv, normals, double_sided, folder, cid)
            if shape_id < 0:
                raise RuntimeError(f"pybullet could not create the visual shape of mesh_id {mesh_id}")
            color_texture = self._load_texture(color_atlas, os.path.join(folder, "color.png"), cid)
            face_texture = self._load_texture(face_ids, os.path.join(folder, "face_ids.png"), cid)
        self._meshes[mesh_id] = _Mesh(
            shape_id=shape_id,
            color_texture=color_texture,
            face_texture=face_texture,
            n_faces=n_faces,
            hull_points=_hull_points(vertices[np.unique(faces)]),
        )

    def _inline_shape(self, tri, face_uv, normals, double_sided, cid) -> int:
        """Visual shape from memory: every corner unshared, so each face has its own uv."""
        corners = tri.reshape(-1, 3)
        uvs = np.repeat(face_uv, 3, axis=0)
        corner_normals = np.repeat(normals, 3, axis=0)
        if double_sided:  # the same faces reversed, with the same texel and flipped normals
            corners = np.concatenate([corners, tri[:, ::-1].reshape(-1, 3)])
            uvs = np.concatenate([uvs, uvs])
            corner_normals = np.concatenate([corner_normals, -corner_normals])
        return self._p.createVisualShape(
            self._p.GEOM_MESH,
            vertices=corners.tolist(),
            indices=list(range(len(corners))),
            uvs=uvs.tolist(),
            normals=corner_normals.tolist(),
            rgbaColor=[1.0, 1.0, 1.0, 1.0],
            physicsClientId=cid,
        )

    def _obj_shape(self, vertices, faces, face_uv, normals, double_sided, folder, cid) -> int:
        """Visual shape from an OBJ file (big meshes): corners share vertices, not uvs."""
        n = len(faces)
        f = np.arange(1, n + 1)
        rows = np.column_stack([faces[:, 0] + 1, f, f, faces[:, 1] + 1, f, f, faces[:, 2] + 1, f, f])
        parts = [
            ("v %.9g %.9g %.9g\n" * len(vertices)) % tuple(vertices.ravel()),
            ("vt %.9g %.9g\n" * n) % tuple(face_uv.ravel()),
            ("vn %.9g %.9g %.9g\n" * n) % tuple(normals.ravel()),
            ("f %d/%d/%d %d/%d/%d %d/%d/%d\n" * n) % tuple(rows.ravel()),
        ]
        if double_sided:
            back = np.column_stack([faces[:, 2] + 1, f, f + n, faces[:, 1] + 1, f, f + n, faces[:, 0] + 1, f, f + n])
            parts.insert(3, ("vn %.9g %.9g %.9g\n" * n) % tuple((-normals).ravel()))
            parts.append(("f %d/%d/%d %d/%d/%d %d/%d/%d\n" * n) % tuple(back.ravel()))
        path = os.path.join(folder, "mesh.obj")
        with open(path, "w", encoding="ascii") as fh:
            fh.writelines(parts)
        return self._p.createVisualShape(
            self._p.GEOM_MESH, fileName=path, rgbaColor=[1.0, 1.0, 1.0, 1.0], physicsClientId=cid
        )

    def _load_texture(self, image: np.ndarray, path: str, cid: int) -> int:
        if not cv2.imwrite(path, image[:, :, ::-1]):  # PNG: lossless, so face ids survive
            raise RuntimeError(f"could not write the texture {path}")
        texture = self._p.loadTexture(path, physicsClientId=cid)
        if texture < 0:
            raise RuntimeError(f"pybullet could not load the texture {path}")
        return texture

    # ----------------------------------------------------------------------------------
    # rendering
    # ----------------------------------------------------------------------------------
    def render(
        self,
        K: np.ndarray,
        width: int,
        height: int,
        objects: Sequence[RenderObject],
        rgb: bool = False,
        face_ids: bool = False,
        light: Light | None = None,
    ) -> RenderOutput:
        """Render ``objects`` together: each pixel shows the nearest surface.

        Args:
            K: (3, 3) intrinsics, pixels (OpenCV; pixel centres at integer coordinates).
            width, height: image size, pixels.
            objects: ``(mesh_id, R_m2c (3, 3), t_m2c (3,) m)`` per object; a mesh may repeat.
            rgb: also return the shaded colour image.
            face_ids: also return the index of the face seen at each pixel.
            light: lighting of the RGB image (default :class:`Light`, a headlight).

        Returns:
            :class:`RenderOutput` with depth (H, W) float32 m, instance (H, W) int32 index into
            ``objects`` (-1 background), and rgb / face when asked for.
        """
        cid = self._cid()
        K, width, height = _check_camera(K, width, height)
        objs = self._check_objects(objects)
        if light is not None and not isinstance(light, Light):
            raise TypeError(f"light must be a uni6d.render.Light or None, got {type(light).__name__}")
        window = self._window(K, width, height, objs)
        out = _empty_output(height, width, rgb, face_ids)
        if window is None:  # nothing in view
            return out
        uid_to_index = self._place(objs, cid)
        passes = []
        if face_ids:
            passes.append(("face", _ALBEDO_LIGHT))
        if rgb or not face_ids:
            passes.append(("color", light or Light()))
        x0, y0, x1, y1 = window
        for k, (texture_kind, pass_light) in enumerate(passes):
            self._set_textures(objs, texture_kind, cid)
            colour, z, seg = self._capture(K, window, pass_light, cid)
            if k == 0:
                instance = _instance_map(seg, uid_to_index)
                fg = instance >= 0
                out.instance[y0:y1, x0:x1] = instance
                depth = self._linear_depth(z)
                depth[~fg] = 0.0
                out.depth_m[y0:y1, x0:x1] = depth
            if texture_kind == "face":
                c = colour.astype(np.int32)
                code = c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16)  # the atlas's 24-bit face ids
                out.face[y0:y1, x0:x1] = np.where(fg, code, -1)
            elif rgb:
                out.rgb[y0:y1, x0:x1] = np.where(fg[..., None], colour, 0)
        return out

    def render_each(
        self, K: np.ndarray, width: int, height: int, objects: Sequence[RenderObject]
    ) -> list[RenderOutput]:
        """Render every object alone: its full silhouette and depth, ignoring the others.

        Args: as :meth:`render`.

        Returns:
            One :class:`RenderOutput` per object, in order; in output ``i`` the instance map is
            ``i`` on the object and -1 elsewhere.
        """
        self._cid()
        K, width, height = _check_camera(K, width, height)
        objs = self._check_objects(objects)
        outputs = []
        for i, obj in enumerate(objs):
            alone = self.render(K, width, height, [obj])
            instance = np.where(alone.instance >= 0, np.int32(i), np.int32(-1))
            outputs.append(RenderOutput(depth_m=alone.depth_m, instance=instance))
        return outputs

    # ----------------------------------------------------------------------------------
    # internals
    # ----------------------------------------------------------------------------------
    def _check_objects(self, objects) -> list[tuple[int, np.ndarray, np.ndarray]]:
        if isinstance(objects, (str, bytes)) or not isinstance(objects, Sequence):
            raise TypeError(f"objects must be a sequence of (mesh_id, R_m2c, t_m2c), got {type(objects).__name__}")
        out = []
        for i, obj in enumerate(objects):
            if not isinstance(obj, Sequence) or len(obj) != 3:
                raise ValueError(f"objects[{i}] must be (mesh_id, R_m2c (3, 3), t_m2c (3,)), got {obj!r}")
            mesh_id, R, t = obj
            check_integer(mesh_id, f"objects[{i}] mesh_id")
            if int(mesh_id) not in self._meshes:
                raise KeyError(
                    f"objects[{i}]: mesh_id {int(mesh_id)} is not registered (known: {list(self.mesh_ids)}); call add_mesh first"
                )
            R = np.asarray(R, dtype=np.float64)
            t = np.asarray(t, dtype=np.float64).reshape(-1)
            if R.shape != (3, 3) or not np.all(np.isfinite(R)):
                raise ValueError(f"objects[{i}] R_m2c must be a finite (3, 3) rotation, got shape {R.shape}")
            if np.abs(R.T @ R - np.eye(3)).max() > _ROTATION_TOLERANCE or np.linalg.det(R) < 0:
                raise ValueError(f"objects[{i}] R_m2c is not a rotation (R^T R != I or det < 0)")
            if t.shape != (3,) or not np.all(np.isfinite(t)):
                raise ValueError(f"objects[{i}] t_m2c must be a finite (3,) translation in metres, got shape {t.shape}")
            out.append((int(mesh_id), R, t))
        return out

    def _window(self, K, width, height, objs) -> tuple[int, int, int, int] | None:
        """Pixel box (x0, y0, x1, y1) covering every object's projection, or None if none shows."""
        full = (0, 0, width, height)
        if not objs:
            return None
        if not self.crop_to_objects:
            return full
        boxes = []
        for mesh_id, R, t in objs:
            pts = self._meshes[mesh_id].hull_points @ R.T + t
            if np.any(pts[:, 2] <= self.near_m * _NEAR_SAFETY):
                return full  # partly behind the near plane: the projected hull bounds nothing
            u = K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 1] * pts[:, 1] / pts[:, 2] + K[0, 2]
            v = K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]
            # a pixel is covered when its integer centre is inside; one pixel of margin
            # absorbs the rasteriser's rounding
            x0, x1 = max(0, math.floor(u.min()) - 1), min(width, math.floor(u.max()) + 2)
            y0, y1 = max(0, math.floor(v.min()) - 1), min(height, math.floor(v.max()) + 2)
            if x1 > x0 and y1 > y0:
                boxes.append((x0, y0, x1, y1))
        if not boxes:
            return None
        b = np.array(boxes)
        return int(b[:, 0].min()), int(b[:, 1].min()), int(b[:, 2].max()), int(b[:, 3].max())

    def _place(self, objs, cid) -> dict[int, int]:
        """Pose one pooled body per object, hide the rest; returns {body uid: object index}."""
        p = self._p
        used: dict[int, int] = {}
        counts: dict[int, int] = {}
        for i, (mesh_id, R, t) in enumerate(objs):
            mesh = self._meshes[mesh_id]
            k = counts.get(mesh_id, 0)
            counts[mesh_id] = k + 1
            if k == len(mesh.bodies):
                uid = p.createMultiBody(baseMass=0, baseVisualShapeIndex=mesh.shape_id, physicsClientId=cid)
                if uid < 0:
                    raise RuntimeError(f"pybullet could not create a body for mesh_id {mesh_id}")
                mesh.bodies.append(_Body(uid))
            body = mesh.bodies[k]
            p.resetBasePositionAndOrientation(body.uid, t.tolist(), _quaternion_xyzw(R), physicsClientId=cid)
            if not body.visible:
                p.changeVisualShape(body.uid, -1, rgbaColor=[1.0, 1.0, 1.0, 1.0], physicsClientId=cid)
                body.visible = True
            used[body.uid] = i
        for mesh in self._meshes.values():
            for body in mesh.bodies:
                if body.visible and body.uid not in used:
                    # alpha 0: TinyRenderer skips the body entirely (no colour, depth or id)
                    p.changeVisualShape(body.uid, -1, rgbaColor=[1.0, 1.0, 1.0, 0.0], physicsClientId=cid)
                    body.visible = False
        return used

    def _set_textures(self, objs, kind: str, cid: int) -> None:
        counts: dict[int, int] = {}
        for mesh_id, _, _ in objs:
            mesh = self._meshes[mesh_id]
            k = counts.get(mesh_id, 0)
            counts[mesh_id] = k + 1
            body = mesh.bodies[k]
            texture = mesh.face_texture if kind == "face" else mesh.color_texture
            if body.texture != texture:
                self._p.changeVisualShape(body.uid, -1, textureUniqueId=texture, physicsClientId=cid)
                body.texture = texture

    def _capture(self, K, window, light: Light, cid):
        """One getCameraImage of the window: (h, w, 3) uint8 colour, (h, w) z-buffer, (h, w) ids."""
        x0, y0, x1, y1 = window
        w, h = x1 - x0, y1 - y0
        K_win = K.copy()
        K_win[0, 2] -= x0
        K_win[1, 2] -= y0
        result = self._p.getCameraImage(
            w,
            h,
            viewMatrix=_VIEW_MATRIX,
            projectionMatrix=self._projection(K_win, w, h),
            renderer=self._p.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=_light_direction(light.direction),
            lightColor=list(light.color),
            lightAmbientCoeff=light.ambient,
            lightDiffuseCoeff=light.diffuse,
            lightSpecularCoeff=light.specular,
            physicsClientId=cid,
        )
        colour = np.asarray(result[2], dtype=np.uint8).reshape(h, w, 4)[..., :3]
        z = np.asarray(result[3], dtype=np.float32).reshape(h, w)
        seg = np.asarray(result[4], dtype=np.int64).reshape(h, w)
        return colour, z, seg

    def _projection(self, K, width, height) -> list[float]:
        """OpenGL projection from K, column-major, with TinyRenderer's principal-point terms."""
        n, f = self.near_m, self.far_m
        P = np.array(
            [
                [2 * K[0, 0] / width, -2 * K[0, 1] / width, 1 - 2 * K[0, 2] / width, 0.0],
                [0.0, 2 * K[1, 1] / height, 2 * (K[1, 2] + 1) / height - 1, 0.0],
                [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
                [0.0, 0.0, -1.0, 0.0],
            ]
        )
        return P.T.reshape(-1).tolist()

    def _linear_depth(self, z: np.ndarray) -> np.ndarray:
        n, f = self.near_m, self.far_m
        return (f * n / (f - (f - n) * z.astype(np.float64))).astype(np.float32)


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------
def _check_camera(K, width, height) -> tuple[np.ndarray, int, int]:
    K = check_intrinsics(K, "K")
    return K, check_positive_int(width, "width", " (pixels)"), check_positive_int(height, "height", " (pixels)")


def _check_faces(faces, n_vertices: int) -> np.ndarray:
    arr = np.asarray(faces)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"faces must have shape (F, 3) with F >= 1, got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"faces must be integer vertex indices, got dtype {arr.dtype}")
    if arr.min() < 0 or arr.max() >= n_vertices:
        raise ValueError(f"faces must index vertices in [0, {n_vertices}), got [{arr.min()}, {arr.max()}]")
    if len(arr) > _MAX_FACES:
        raise ValueError(f"faces: at most {_MAX_FACES} faces (24-bit face ids), got {len(arr)}")
    return arr.astype(np.int64, copy=False)


def _check_vertex_colors(colors, n_vertices: int) -> np.ndarray | None:
    if colors is None:
        return None
    arr = np.asarray(colors)
    if arr.shape != (n_vertices, 3):
        raise ValueError(f"vertex_colors must have shape ({n_vertices}, 3) (one RGB per vertex), got {arr.shape}")
    if arr.dtype != np.uint8:
        raise TypeError(f"vertex_colors must be uint8 RGB in [0, 255], got dtype {arr.dtype}")
    return arr


def _light_direction(direction) -> list[float]:
    """The light direction for pybullet, nudged off the z axis.

    TinyRenderer builds a look-at frame for the light with z as the up vector; a direction
    exactly along z (the headlight) makes it degenerate and dims every surface by ~20 %.
    A tilt of 1e-3 rad removes that and changes n . l by < 1e-6.
    """
    x, y, z = (float(c) for c in direction)
    if math.hypot(x, y) < _LIGHT_AXIS_NUDGE * abs(z):
        y += _LIGHT_AXIS_NUDGE * abs(z)
    return [x, y, z]


def _hull_points(points: np.ndarray) -> np.ndarray:
    """Vertices of the convex hull (their projection bounds the mesh's); all points if flat."""
    if len(points) < 5:
        return points
    from scipy.spatial import ConvexHull, QhullError

    try:
        return points[ConvexHull(points).vertices]
    except QhullError:  # flat or collinear
        return points


def _quaternion_xyzw(R: np.ndarray) -> list[float]:
    """pybullet's quaternion order is (x, y, z, w); ours (uni6d.conventions) is (w, x, y, z)."""
    from uni6d.geometry import matrix_to_quaternion

    w, x, y, z = np.asarray(matrix_to_quaternion(R), dtype=np.float64)
    return [float(x), float(y), float(z), float(w)]


def _instance_map(seg: np.ndarray, uid_to_index: dict[int, int]) -> np.ndarray:
    """pybullet body unique ids (-1 background) -> indices into ``objects`` (-1 background)."""
    uids = seg & ((1 << 24) - 1)  # low 24 bits: the body id (high bits carry a link index)
    lut = np.full(max(uid_to_index) + 2, -1, np.int32)
    for uid, index in uid_to_index.items():
        lut[uid + 1] = index
    valid = (seg >= 0) & (uids <= max(uid_to_index))
    return np.where(valid, lut[np.where(valid, uids, -1) + 1], np.int32(-1)).astype(np.int32)


def _empty_output(height: int, width: int, rgb: bool, face_ids: bool) -> RenderOutput:
    return RenderOutput(
        depth_m=np.zeros((height, width), np.float32),
        instance=np.full((height, width), -1, np.int32),
        rgb=np.zeros((height, width, 3), np.uint8) if rgb else None,
        face=np.full((height, width), -1, np.int32) if face_ids else None,
    )
