"""Pure array kernels that turn ray hits into maps: interpolation, tangent-space normals,
height -> depth, height -> derived normals, and map encodings.

Conventions (docs/CONVENTIONS.md): height + outward in object units; depth white = deep;
tangent frame B = w * cross(N, T); normal rgb = n * 0.5 + 0.5 with green +B ('gl') or -B ('dx');
maps are (H, W[, C]) with row 0 at the top (v = 1).
"""

import numpy as np


def interpolate(values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex values at samples.

    Parameters
    ----------
    values : (n, k) float
    faces : (m, 3) int
    face : (s,) int
        Face of each sample.
    bary : (s, 3) float
        Weights of the face's corners 0, 1, 2.

    Returns
    -------
    (s, k) float32
    """
    values = np.asarray(values, dtype=np.float32)
    bary = np.asarray(bary, dtype=np.float32)
    corners = faces[face]  # (s, 3)
    out = values[corners[:, 0]] * bary[:, 0:1]
    out += values[corners[:, 1]] * bary[:, 1:2]
    out += values[corners[:, 2]] * bary[:, 2:3]
    return out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (..., 3) arrays (faster than np.cross for long arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def normalize(vectors: np.ndarray, fallback: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Unit vectors along the last axis; zero-length rows become ``fallback``."""
    vectors = np.asarray(vectors)
    length = np.sqrt(np.einsum("...i,...i->...", vectors, vectors))[..., None]
    bad = length[..., 0] < 1e-20
    out = vectors / np.where(length < 1e-20, 1.0, length)
    if bad.any():
        out[bad] = fallback
    return out


def world_to_tangent(n_world: np.ndarray, tangent: np.ndarray, normal: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Express world-space normals in the pixel tangent frame, exactly inverting the renderer.

    The renderer decodes ``n = normalize(t.x * T + t.y * B + t.z * N)`` with the interpolated
    (not re-normalised) T and N and ``B = w * cross(N, T)``; this solves ``[T B N] t = n`` and
    normalises, so baking then rendering returns the high-poly normal.

    Parameters
    ----------
    n_world : (s, 3) float
        Unit high-poly normals.
    tangent, normal : (s, 3) float
        Interpolated per-vertex tangent xyz and normal at the sample.
    w : (s,) float
        Tangent sign, +1 or -1.

    Returns
    -------
    (s, 3) float32
        Unit tangent-space normals (x along T, y along B, z along N). Computed in float32 when
        every input is float32, else in float64.
    """
    dt = np.result_type(n_world, tangent, normal, np.float32)
    planes = [np.ascontiguousarray(np.asarray(a, dtype=dt).T) for a in (n_world, tangent, normal)]
    return world_to_tangent_planar(*planes, np.asarray(w, dtype=dt)).T.astype(np.float32)


def world_to_tangent_planar(n_world: np.ndarray, tangent: np.ndarray, normal: np.ndarray, w: np.ndarray) -> np.ndarray:
    """:func:`world_to_tangent` on component planes: every argument is ``(3, s)`` (x, y, z rows).

    Solves ``[T B N] t = n`` by Cramer's rule: with ``B = w (N x T)``, the rows of the adjugate
    are ``B x N``, ``N x T`` and ``T x B``, and ``det = T . (B x N)``.

    Returns
    -------
    (3, s) float, the inputs' dtype
        Unit tangent-space normals; (0, 0, 1) where the frame is degenerate.
    """
    tx, ty, tz = tangent
    nx, ny, nz = normal
    # N x T, then B = w (N x T)
    cx, cy, cz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
    bx, by, bz = w * cx, w * cy, w * cz
    # B x N and T x B
    rx, ry, rz = by * nz - bz * ny, bz * nx - bx * nz, bx * ny - by * nx
    qx, qy, qz = ty * bz - tz * by, tz * bx - tx * bz, tx * by - ty * bx
    det = tx * rx + ty * ry + tz * rz
    mx, my, mz = n_world
    out = np.empty_like(np.asarray(n_world))
    out[0] = mx * rx + my * ry + mz * rz
    out[1] = mx * cx + my * cy + mz * cz
    out[2] = mx * qx + my * qy + mz * qz
    bad = np.abs(det) < 1e-12
    # dividing by det keeps the sign (det < 0 never happens for a valid frame, but be exact)
    out /= np.where(bad, 1.0, det)
    length = np.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    bad |= ~(length > 1e-20)
    out /= np.where(bad, 1.0, length)
    if bad.any():
        out[:, bad] = np.array([[0.0], [0.0], [1.0]], dtype=out.dtype)
    return out


Z_MIN = 1.0 / 256.0  # smallest tangent-space z a baked normal keeps (see fold_to_hemisphere)


def fold_to_hemisphere(t: np.ndarray, z_min: float = Z_MIN) -> tuple[np.ndarray, np.ndarray]:
    """Fold tangent-space normals that face away from the low surface onto its horizon, in place.

    A tangent-space normal map can only light normals with z > 0; a high-poly normal with
    z < z_min (an overhang, or a cage ray that met the far side of a thin part) keeps its xy
    direction and gets z = z_min, renormalised.

    Parameters
    ----------
    t : (3, s) float
        Unit tangent-space normals as component planes (x, y, z rows).

    Returns
    -------
    t, folded : ((3, s) float, (s,) bool)
    """
    low = t[2] < z_min
    if low.any():
        xy = np.sqrt(t[0, low] ** 2 + t[1, low] ** 2)
        scale = np.where(xy > 1e-20, np.sqrt(1.0 - z_min * z_min) / np.maximum(xy, 1e-20), 0.0)
        t[0, low] *= scale
        t[1, low] *= scale
        t[2, low] = np.where(xy > 1e-20, z_min, 1.0)
    return t, low


def height_range(height: np.ndarray, valid: np.ndarray) -> tuple[float, float]:
    """(min, max) of ``height`` over ``valid`` texels; (0, 0) when none."""
    if not valid.any():
        return 0.0, 0.0
    h = height[valid]
    return float(h.min()), float(h.max())


def height_to_depth(height: np.ndarray, h_min: float, h_max: float) -> np.ndarray:
    """The lecture's inverse height, normalised: ``depth = (h_max - h) / (h_max - h_min)``.

    Parameters
    ----------
    height : ndarray float
        Object units, + outward.
    h_min, h_max : float
        Range over the covered texels that hit.

    Returns
    -------
    depth : ndarray float32 in [0, 1]
        1 = deepest (white), 0 = highest. A flat map (h_max == h_min) is all 0.
    """
    span = h_max - h_min
    if span <= 0:
        return np.zeros(np.shape(height), dtype=np.float32)
    return np.clip((h_max - np.asarray(height, dtype=np.float64)) / span, 0.0, 1.0).astype(np.float32)


def derived_normals(
    height: np.ndarray,
    scale_u: np.ndarray,
    scale_v: np.ndarray,
    mask: np.ndarray | None = None,
    map_shape: tuple[int, int] | None = None,
) -> np.ndarray:
    """Tangent-space normals of the displaced surface ``P + height * N`` from a height map.

    Central differences of the height map, converted from per-texel to per-object-unit slopes
    with the low-poly's local parametrisation scale: ``dh/dx_T = (dh/du) / |dP/du|`` and
    ``dh/dy_B = (dh/dv) / |dP/dv|``; then ``n = normalize(-dh/dx_T, -dh/dy_B, 1)``.

    Parameters
    ----------
    height : (H, W) float
        Object units; padded beyond the charts so edge differences stay inside the chart.
    scale_u, scale_v : (H, W) float
        ``|dP/du|`` and ``|dP/dv|`` (object units per UV unit) of the face under each texel.
    mask : (H, W) bool, optional
        Only these texels are computed; the others are (0, 0, 1).
    map_shape : (int, int), optional
        (rows, columns) of the whole map when ``height`` is a band of its rows (texels per UV
        unit); default ``height.shape``.

    Returns
    -------
    (H, W, 3) float32
        Unit normals, x along T (+u), y along B (+v, up in the image).
    """
    h = np.asarray(height, dtype=np.float64)
    rows, cols = h.shape if map_shape is None else map_shape
    su = np.asarray(scale_u, dtype=np.float64)
    sv = np.asarray(scale_v, dtype=np.float64)
    # central differences inside, one-sided at the borders (as numpy.gradient), in texels
    dh_dc = np.zeros_like(h)
    dh_dr = np.zeros_like(h)
    if h.shape[1] > 1:
        np.subtract(h[:, 2:], h[:, :-2], out=dh_dc[:, 1:-1])
        dh_dc[:, 1:-1] *= 0.5
        dh_dc[:, 0] = h[:, 1] - h[:, 0]
        dh_dc[:, -1] = h[:, -1] - h[:, -2]
    if h.shape[0] > 1:
        np.subtract(h[2:], h[:-2], out=dh_dr[1:-1])
        dh_dr[1:-1] *= 0.5
        dh_dr[0] = h[1] - h[0]
        dh_dr[-1] = h[-1] - h[-2]
    n = np.zeros(h.shape + (3,), dtype=np.float32)
    if mask is None:
        sel = (Ellipsis,)
    else:
        sel = np.nonzero(mask)
        n[..., 2] = 1.0
        dh_dc, dh_dr, su, sv = dh_dc[sel], dh_dr[sel], su[sel], sv[sel]
    # slopes per object unit; the row index grows downwards, v upwards
    with np.errstate(divide="ignore", invalid="ignore"):
        gx = np.where(su > 0, dh_dc * (cols / su), 0.0)
        gy = np.where(sv > 0, dh_dr * (-rows / sv), 0.0)
    inv = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    n[sel + (0,)] = -gx * inv
    n[sel + (1,)] = -gy * inv
    n[sel + (2,)] = inv
    return n


def encode_normals(normals: np.ndarray, normal_y: str = "gl") -> np.ndarray:
    """Unit tangent-space normals -> rgb in [0, 1] (``n * 0.5 + 0.5``; 'dx' flips green)."""
    n = np.array(normals, dtype=np.float32, copy=True)
    if normal_y == "dx":
        n[..., 1] = -n[..., 1]
    return n * 0.5 + 0.5


def decode_normals(rgb: np.ndarray, normal_y: str = "gl") -> np.ndarray:
    """rgb in [0, 1] -> tangent-space normals (not re-normalised); inverse of encode_normals."""
    n = np.asarray(rgb, dtype=np.float32)[..., :3] * 2.0 - 1.0
    if normal_y == "dx":
        n = n * np.array([1.0, -1.0, 1.0], dtype=np.float32)
    return n


def uv_per_object_unit(positions: np.ndarray, uvs: np.ndarray, faces: np.ndarray) -> float:
    """Mean UV length per object length: ``sqrt(sum UV area / sum 3-D area)``."""
    p = np.asarray(positions, dtype=np.float64)[faces]
    t = np.asarray(uvs, dtype=np.float64)[faces]
    area3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    area2 = (
        0.5
        * np.abs(
            (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
            - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0])
        ).sum()
    )
    return float(np.sqrt(area2 / area3)) if area3 > 0 else 0.0


def face_uv_scale(positions: np.ndarray, uvs: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-face ``|dP/du|`` and ``|dP/dv|`` (object units per UV unit).

    Returns
    -------
    scale_u, scale_v : (m,) float64
        0 for faces with degenerate UVs.
    """
    p = np.asarray(positions, dtype=np.float64)[faces]
    t = np.asarray(uvs, dtype=np.float64)[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    good = np.abs(det) > 1e-20
    inv = np.where(good, 1.0 / np.where(good, det, 1.0), 0.0)[:, None]
    dp_du = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv
    dp_dv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * inv
    return np.linalg.norm(dp_du, axis=1), np.linalg.norm(dp_dv, axis=1)
