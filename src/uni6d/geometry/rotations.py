"""Rotation representations and conversions on SO(3).

Conventions (``uni6d.conventions``, stated once here):

- Column vectors: a rotation ``R`` acts as ``x' = R @ x``; for poses ``R`` is ``R_m2c``.
- Quaternions are real-first ``(w, x, y, z)``, unit norm; returned with ``w >= 0``.
- Axis-angle ``aa = angle * axis`` (radians, right-hand rule), angle in ``[0, pi]``.
- 6D representation (Zhou et al. 2019): the first two **columns** of ``R`` concatenated,
  ``d6 = (R[0,0], R[1,0], R[2,0], R[0,1], R[1,1], R[2,1])`` = ``(r11, r21, r31, r12, r22, r32)``,
  i.e. ``d6[..., :3]`` is column 0 and ``d6[..., 3:]`` is column 1 (not the rows, as in
  some other libraries). Gram-Schmidt maps any non-degenerate 6-vector back to SO(3).

Every function is written once in torch and accepts numpy too (``_numpy_or_torch``): numpy
in -> computed in float64 -> numpy out with the dtype of the first numpy argument; torch in ->
torch out on the same device and (promoted) float dtype, autograd intact. Leading batch
dims ``*`` broadcast. The exception is :func:`project_to_so3`, numpy only: it serves analysis
(chordal means, rotation readouts), where numpy's SVD gives the same numbers as before.
"""

from __future__ import annotations

import functools
import inspect
import math
from typing import Callable, Mapping, Union

import numpy as np
import torch

from uni6d.geometry.checks import as_float64_array, check_finite, check_last_dim, check_matrix_shape

__all__ = [
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "rotation_6d_to_matrix",
    "matrix_to_rotation_6d",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "geodesic_angle",
    "random_rotations",
    "is_rotation_matrix",
    "project_to_so3",
]

Array = Union[np.ndarray, torch.Tensor]


# --------------------------------------------------------------------------------------
# numpy / torch dispatch (private, shared inside uni6d.geometry)
# --------------------------------------------------------------------------------------
def _numpy_or_torch(*array_args: str, checks: Mapping[str, Callable] | None = None) -> Callable:
    """Decorator: run a torch implementation on numpy or torch inputs.

    The parameters named in ``array_args`` are converted to tensors before the call:

    - If any of them is a torch tensor, the others (numpy, lists, scalars) become tensors of
      the promoted float dtype of the torch inputs, on the first tensor's device, and the
      result is returned as is (torch, autograd intact). Integer tensors are promoted.
    - Otherwise everything becomes a float64 CPU tensor and every tensor in the result
      (also inside a tuple/list) is returned as numpy: floating results with the dtype of the
      first numpy argument (float64 when it is not floating or there is none), bool and
      integer results with their own dtype.

    ``checks`` maps a parameter name to a validator called on the raw value when it is not a
    torch tensor (e.g. ``check_intrinsics`` on a numpy ``K``; value checks on tensors would
    synchronise the device). ``None`` values are passed through untouched.
    """
    checks = dict(checks or {})

    def decorator(fn: Callable) -> Callable:
        signature = inspect.signature(fn)
        unknown = (set(array_args) | set(checks)) - set(signature.parameters)
        if unknown:  # a programming error in this package, not a user error
            raise RuntimeError(f"{fn.__name__} has no parameters {sorted(unknown)}")

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            bound = signature.bind(*args, **kwargs)
            names = [n for n in array_args if bound.arguments.get(n) is not None]
            values = {n: bound.arguments[n] for n in names}
            for name, check in checks.items():
                value = bound.arguments.get(name)
                if value is not None and not isinstance(value, torch.Tensor):
                    check(value, name)
            tensors = [v for v in values.values() if isinstance(v, torch.Tensor)]
            if tensors:
                floats = [t.dtype for t in tensors if t.is_floating_point()]
                dtype = functools.reduce(torch.promote_types, floats) if floats else torch.get_default_dtype()
                device = tensors[0].device
                out_dtype = None
            else:
                dtype, device = torch.float64, torch.device("cpu")
                first = next((v for v in values.values() if isinstance(v, (np.ndarray, np.generic))), None)
                out_dtype = first.dtype if first is not None and np.issubdtype(first.dtype, np.floating) else np.float64
            for name, value in values.items():
                if isinstance(value, torch.Tensor):
                    bound.arguments[name] = value if value.dtype == dtype else value.to(dtype)
                    continue
                try:
                    array = np.asarray(value, dtype=np.float64)
                except (TypeError, ValueError):
                    raise TypeError(
                        f"{name} must be a numpy array or torch tensor of numbers, got {type(value).__name__}"
                    ) from None
                if not array.flags.writeable:  # e.g. np.broadcast_to; torch warns on those
                    array = array.copy()
                bound.arguments[name] = torch.as_tensor(array, dtype=dtype, device=device)
            result = fn(*bound.args, **bound.kwargs)
            return result if out_dtype is None else _to_numpy(result, out_dtype)

        return wrapper

    return decorator


def _to_numpy(result, float_dtype):
    """Tensors (possibly inside a tuple/list) -> numpy; floating ones cast to ``float_dtype``."""
    if isinstance(result, torch.Tensor):
        array = result.detach().cpu().numpy()
        return array.astype(float_dtype, copy=False) if np.issubdtype(array.dtype, np.floating) else array
    if isinstance(result, (tuple, list)):
        return type(result)(_to_numpy(r, float_dtype) for r in result)
    return result


def _resolve_dtype(dtype) -> tuple[bool, torch.dtype]:
    """``dtype`` of a constructor: a torch dtype -> (True, it); a numpy dtype -> (False, its torch twin)."""
    if isinstance(dtype, torch.dtype):
        return True, dtype
    try:
        np_dtype = np.dtype(dtype)
        return False, torch.from_numpy(np.zeros(0, dtype=np_dtype)).dtype
    except (TypeError, ValueError):
        raise TypeError(f"dtype must be a numpy or torch dtype, got {dtype!r}") from None


def _safe_sqrt(x: torch.Tensor) -> torch.Tensor:
    """sqrt with a zero (not infinite) gradient at 0, for norms that may vanish."""
    positive = x > 0
    return torch.where(positive, torch.sqrt(torch.where(positive, x, torch.ones_like(x))), torch.zeros_like(x))


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(*, 3) -> (*, 3, 3) cross-product matrix, ``skew(v) @ x = v x x``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape + (3,))


def _vee(S: torch.Tensor) -> torch.Tensor:
    """(*, 3, 3) -> (*, 3): ``(S - S^T)`` vee map, i.e. ``2 * v`` for ``S = skew(v)`` (plus symmetric)."""
    return torch.stack([S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], dim=-1)


# --------------------------------------------------------------------------------------
# quaternions
# --------------------------------------------------------------------------------------
@_numpy_or_torch("R")
def matrix_to_quaternion(R: Array) -> Array:
    """Rotation matrix to unit quaternion.

    Picks the best-conditioned of the four branches (largest of ``1 + tr``, ``1 + 2 R_ii - tr``)
    so it is accurate for every rotation, 180 degrees included, and differentiable.

    Args:
        R: (*, 3, 3) rotation matrices.

    Returns:
        (*, 4) quaternions ``(w, x, y, z)`` with ``w >= 0`` (at exactly 180 degrees, ``w = 0``
        and ``q`` and ``-q`` are equally valid; one of them is returned).
    """
    check_matrix_shape(R, 3, 3, "R")
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # Row i is 4 * q_i * q (q_i the i-th component); its norm 4|q_i| is >= 2 for the best row.
    candidates = torch.stack(
        [
            torch.stack([1 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01], dim=-1),
            torch.stack([r21 - r12, 1 + r00 - r11 - r22, r01 + r10, r02 + r20], dim=-1),
            torch.stack([r02 - r20, r01 + r10, 1 - r00 + r11 - r22, r12 + r21], dim=-1),
            torch.stack([r10 - r01, r02 + r20, r12 + r21, 1 - r00 - r11 + r22], dim=-1),
        ],
        dim=-2,
    )
    diagonal = torch.diagonal(candidates, dim1=-2, dim2=-1)
    best = diagonal.argmax(dim=-1, keepdim=True)
    chosen = torch.gather(candidates, -2, best[..., None].expand(best.shape[:-1] + (1, 4))).squeeze(-2)
    q = chosen / torch.linalg.vector_norm(chosen, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


@_numpy_or_torch("q")
def quaternion_to_matrix(q: Array) -> Array:
    """Quaternion to rotation matrix; ``q`` need not be unit (it is normalised).

    Args:
        q: (*, 4) quaternions ``(w, x, y, z)``, non-zero.

    Returns:
        (*, 3, 3) rotation matrices.

    Raises:
        ValueError: if ``q`` has the wrong shape or any quaternion has zero norm.
    """
    check_last_dim(q, 4, "q")
    norm2 = (q * q).sum(-1)
    if bool((norm2 == 0).any()):
        raise ValueError("q must have non-zero norm, got a zero quaternion")
    w, x, y, z = q.unbind(-1)
    s = 2.0 / norm2  # normalises q implicitly
    R = torch.stack(
        [
            1 - s * (y * y + z * z),
            s * (x * y - z * w),
            s * (x * z + y * w),
            s * (x * y + z * w),
            1 - s * (x * x + z * z),
            s * (y * z - x * w),
            s * (x * z - y * w),
            s * (y * z + x * w),
            1 - s * (x * x + y * y),
        ],
        dim=-1,
    )
    return R.reshape(q.shape[:-1] + (3, 3))


# --------------------------------------------------------------------------------------
# 6D representation
# --------------------------------------------------------------------------------------
@_numpy_or_torch("d6")
def rotation_6d_to_matrix(d6: Array) -> Array:
    """6D representation to rotation matrix by Gram-Schmidt (Zhou et al. 2019).

    ``b1 = a1 / |a1|``, ``b2 = normalise(a2 - (b1 . a2) b1)``, ``b3 = b1 x b2``, ``R = [b1 b2 b3]``
    (columns), where ``a1 = d6[..., :3]`` and ``a2 = d6[..., 3:]``.

    Args:
        d6: (*, 6) first two columns of a (possibly non-orthonormal) matrix,
            ``(r11, r21, r31, r12, r22, r32)``.

    Returns:
        (*, 3, 3) proper rotation matrices.

    Raises:
        ValueError: on a wrong shape, or when ``a1`` is zero or ``a2`` is parallel to it.
    """
    check_last_dim(d6, 6, "d6")
    a1, a2 = d6[..., :3], d6[..., 3:]
    n1 = torch.linalg.vector_norm(a1, dim=-1, keepdim=True)
    b1 = a1 / n1
    u2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    n2 = torch.linalg.vector_norm(u2, dim=-1, keepdim=True)
    with torch.no_grad():
        tol = 16 * torch.finfo(d6.dtype).eps
        degenerate = (n1 == 0) | (n2 <= tol * torch.linalg.vector_norm(a2, dim=-1, keepdim=True))
    if bool(degenerate.any()):
        raise ValueError("d6 must hold two non-zero, non-parallel 3-vectors, got a degenerate 6D rotation")
    b2 = u2 / n2
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


@_numpy_or_torch("R")
def matrix_to_rotation_6d(R: Array) -> Array:
    """Rotation matrix to its 6D representation (first two columns).

    Args:
        R: (*, 3, 3) rotation matrices.

    Returns:
        (*, 6) ``(r11, r21, r31, r12, r22, r32)``, i.e. ``cat(R[..., :, 0], R[..., :, 1])``.
    """
    check_matrix_shape(R, 3, 3, "R")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


# --------------------------------------------------------------------------------------
# axis-angle
# --------------------------------------------------------------------------------------
_SMALL_ANGLE2 = 1e-6  # angle^2 below which Taylor series replace sin(t)/t-type ratios


@_numpy_or_torch("aa")
def axis_angle_to_matrix(aa: Array) -> Array:
    """Axis-angle to rotation matrix (Rodrigues), smooth and exact near angle 0.

    ``R = I + A K + B K^2`` with ``K = skew(aa)``, ``A = sin(t)/t``, ``B = (1 - cos t)/t^2``,
    ``t = |aa|``; ``B`` is computed as ``2 sin^2(t/2)/t^2`` (no cancellation) and both use
    their Taylor series for ``t < 1e-3``.

    Args:
        aa: (*, 3) axis * angle, radians.

    Returns:
        (*, 3, 3) rotation matrices.
    """
    check_last_dim(aa, 3, "aa")
    t2 = (aa * aa).sum(-1)
    small = t2 < _SMALL_ANGLE2
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))  # safe: no sqrt(0) in the graph
    A = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, torch.sin(t) / t)
    B = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, 2 * torch.sin(t / 2) ** 2 / (t * t))
    K = _skew(aa)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device)
    return eye + A[..., None, None] * K + B[..., None, None] * (K @ K)


@_numpy_or_torch("R")
def matrix_to_axis_angle(R: Array) -> Array:
    """Rotation matrix to axis-angle, accurate near 0 and near pi.

    Goes through the quaternion (best-conditioned branch): ``angle = 2 atan2(|v|, w)``,
    ``aa = v * angle / |v|``, with a Taylor series for the ratio when ``|v|`` is small.

    Args:
        R: (*, 3, 3) rotation matrices.

    Returns:
        (*, 3) axis * angle, radians, angle in [0, pi] (at exactly pi, ``aa`` and ``-aa`` are
        the same rotation; one is returned).
    """
    check_matrix_shape(R, 3, 3, "R")
    q = matrix_to_quaternion(R)  # w >= 0, unit
    w, v = q[..., 0], q[..., 1:]
    s2 = (v * v).sum(-1)
    small = s2 < _SMALL_ANGLE2
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    # angle / s = 2 asin(s) / s for w >= 0; Taylor: 2 (1 + s^2/6 + 3 s^4/40)
    ratio = torch.where(small, 2 * (1 + s2 / 6 + 3 * s2 * s2 / 40), 2 * torch.atan2(s, w) / s)
    return v * ratio[..., None]


# --------------------------------------------------------------------------------------
# distances, sampling, checks
# --------------------------------------------------------------------------------------
@_numpy_or_torch("R1", "R2")
def geodesic_angle(R1: Array, R2: Array) -> Array:
    """Angle of the relative rotation ``R1^T R2`` (geodesic distance on SO(3)).

    Computed as ``atan2(sin, cos)`` with ``cos = (tr - 1)/2`` and ``sin = |vee(M - M^T)|/2``:
    accurate at 0 and pi (no acos), finite gradient everywhere (0 exactly at angle 0, where the
    distance is not differentiable), smooth in between. Usable in losses.

    Args:
        R1: (*, 3, 3) rotation matrices.
        R2: (*, 3, 3) rotation matrices (broadcast against ``R1``).

    Returns:
        (*,) angles in [0, pi], radians.
    """
    check_matrix_shape(R1, 3, 3, "R1")
    check_matrix_shape(R2, 3, 3, "R2")
    M = R1.transpose(-1, -2) @ R2
    cos = (torch.diagonal(M, dim1=-2, dim2=-1).sum(-1) - 1) / 2
    v = _vee(M)
    sin = _safe_sqrt((v * v).sum(-1)) / 2
    return torch.atan2(sin, cos)


def random_rotations(
    n: int,
    seed: int | torch.Generator | np.random.Generator | None = None,
    *,
    dtype=np.float64,
    device: torch.device | str | None = None,
) -> Array:
    """Rotations drawn uniformly (Haar measure) on SO(3).

    From normalised 4D Gaussian samples (uniform unit quaternions). An int seed draws with a
    CPU torch generator, so it gives the same rotations whatever ``device`` is.

    Args:
        n: number of rotations, >= 0.
        seed: None (fresh entropy), an int, a ``torch.Generator`` or a ``np.random.Generator``
            (one integer is drawn from it to seed the torch generator).
        dtype: a numpy dtype -> numpy array (default float64); a torch dtype -> torch tensor.
        device: torch device of the result (torch dtypes only).

    Returns:
        (n, 3, 3) rotation matrices.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n must be a non-negative int, got {n!r}")
    as_torch, torch_dtype = _resolve_dtype(dtype)
    if not torch_dtype.is_floating_point:
        raise TypeError(f"dtype must be a floating dtype, got {dtype!r}")
    if not as_torch and device is not None:
        raise ValueError(f"device is only for torch dtypes, got device={device!r} with dtype={dtype!r}")
    if isinstance(seed, torch.Generator):
        generator = seed
    else:
        generator = torch.Generator()
        if seed is None:
            generator.seed()
        elif isinstance(seed, np.random.Generator):
            generator.manual_seed(int(seed.integers(0, 2**63 - 1)))
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            generator.manual_seed(int(seed))
        else:
            raise TypeError(f"seed must be None, an int, a torch.Generator or a np.random.Generator, got {seed!r}")
    q = torch.randn((int(n), 4), generator=generator, dtype=torch.float64, device=generator.device)
    R = quaternion_to_matrix(q).to(dtype=torch_dtype, device=device if as_torch else "cpu")
    return R if as_torch else R.numpy()


@_numpy_or_torch("R")
def is_rotation_matrix(R: Array, atol: float = 1e-5) -> Array:
    """Whether each matrix is a proper rotation: ``R^T R = I`` and ``det R = 1`` within ``atol``.

    Args:
        R: (*, 3, 3) matrices.
        atol: absolute tolerance on every entry of ``R^T R - I`` and on ``det R - 1``.

    Returns:
        (*,) bool mask (numpy bool for numpy input).
    """
    check_matrix_shape(R, 3, 3, "R")
    if (
        isinstance(atol, bool)
        or not isinstance(atol, (int, float, np.integer, np.floating))
        or not (math.isfinite(atol) and atol >= 0)
    ):
        raise ValueError(f"atol must be a finite number >= 0, got {atol!r}")
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    orthogonal = ((R.transpose(-1, -2) @ R - eye).abs() <= atol).flatten(-2).all(-1)
    proper = (torch.linalg.det(R) - 1).abs() <= atol
    return orthogonal & proper


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """The rotation nearest to each 3x3 matrix in the Frobenius norm (the chordal projection).

    From the SVD ``M = U S V^T``: ``U diag(1, 1, det(U V^T)) V^T``, so the result is a proper
    rotation (det +1) also where ``det M < 0``. The chordal mean of rotations is the projection
    of their arithmetic mean. Numpy only.

    Args:
        M: (*, 3, 3) matrices (array-like, finite).

    Returns:
        (*, 3, 3) float64 rotation matrices.
    """
    M = as_float64_array(M, "M")
    check_matrix_shape(M, 3, 3, "M")
    check_finite(M, "M")
    U, _, Vt = np.linalg.svd(M)
    D = np.broadcast_to(np.eye(3), M.shape).copy()
    D[..., 2, 2] = np.linalg.det(U @ Vt)
    return U @ D @ Vt
