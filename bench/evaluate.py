"""Accuracy of a tool's maps against :class:`bench.ground_truth.TexelTruth`.

Normals are judged the way a viewer sees them: the tool's tangent-space map is decoded with the
tool's OWN tangent frame (ours: the GLB's TANGENT/NORMAL; Blender: its MikkTSpace loop tangents;
both per docs/CONVENTIONS.md: T and N interpolated without re-orthonormalising,
``B = w * cross(N, T)``, ``n = normalize(t.x T + t.y B + t.z N)``) and compared, in object space, with
the analytic normal of the bumped surface (or the high-poly's interpolated vertex normals where there
is no analytic surface). Differences between tools' tangent frames thus cancel out; what remains is
the bake's error.
"""

from dataclasses import dataclass

import numpy as np

from bench import texels as texels_mod


@dataclass(frozen=True)
class TangentFrame:
    """A low-poly's per-corner tangent frame.

    Attributes
    ----------
    corner_uvs : (nf, 3, 2) float — OpenGL origin
    corner_normals, corner_tangents : (nf, 3, 3) float
    corner_signs : (nf, 3) float — w = +-1, ``B = w * cross(N, T)``
    """

    corner_uvs: np.ndarray
    corner_normals: np.ndarray
    corner_tangents: np.ndarray
    corner_signs: np.ndarray

    @classmethod
    def from_npz(cls, path):
        data = np.load(path)
        return cls(data["corner_uvs"], data["corner_normals"], data["corner_tangents"], data["corner_signs"])

    def save(self, path):
        np.savez(
            path,
            corner_uvs=self.corner_uvs,
            corner_normals=self.corner_normals,
            corner_tangents=self.corner_tangents,
            corner_signs=self.corner_signs,
        )

    def at_texels(self, texels, resolution):
        """Interpolated frame at flat texel indices (NaN where no triangle of this frame covers one).

        Returns
        -------
        T, N : (n, 3) float64 — interpolated, not normalised
        w : (n,) float64 — +-1 (sign of the interpolated w)
        """
        all_t, faces, bary = texels_mod.rasterize(self.corner_uvs, resolution)
        pos = np.searchsorted(all_t, texels)
        pos = np.clip(pos, 0, max(len(all_t) - 1, 0))
        found = (all_t[pos] == texels) if len(all_t) else np.zeros(len(texels), bool)
        T = np.full((len(texels), 3), np.nan)
        N = np.full((len(texels), 3), np.nan)
        w = np.full(len(texels), np.nan)
        f, b = faces[pos[found]], bary[pos[found]]
        T[found] = texels_mod.interpolate(self.corner_tangents, f, b)
        N[found] = texels_mod.interpolate(self.corner_normals, f, b)
        w[found] = np.where(texels_mod.interpolate(self.corner_signs[..., None], f, b)[:, 0] < 0, -1.0, 1.0)
        return T, N, w


def vertex_tangent_frame(corner_uvs, corner_positions, corner_normals):
    """A per-corner frame from UV gradients (Lengyel): accumulate per position+uv+normal corner,
    Gram-Schmidt against N, w from the handedness. Close to, not identical with, MikkTSpace.

    Parameters
    ----------
    corner_uvs : (nf, 3, 2) float
    corner_positions, corner_normals : (nf, 3, 3) float

    Returns
    -------
    TangentFrame
    """
    uv = np.asarray(corner_uvs, np.float64)
    p = np.asarray(corner_positions, np.float64)
    n = np.asarray(corner_normals, np.float64)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    r = np.where(np.abs(det) > 1e-20, 1.0 / np.where(det == 0, 1, det), 0.0)[:, None]
    sdir = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * r
    tdir = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * r
    # weld corners that share position, uv and normal (as MikkTSpace does)
    key = np.concatenate([p, uv, n], axis=-1).reshape(-1, 8)
    _, ident = np.unique(np.round(key, 7), axis=0, return_inverse=True)
    ident = ident.ravel()
    acc_s = np.zeros((ident.max() + 1, 3))
    acc_t = np.zeros_like(acc_s)
    np.add.at(acc_s, ident, np.repeat(sdir, 3, axis=0))
    np.add.at(acc_t, ident, np.repeat(tdir, 3, axis=0))
    nn = n.reshape(-1, 3)
    nn = nn / np.linalg.norm(nn, axis=1, keepdims=True)
    s = acc_s[ident]
    t = s - np.einsum("ij,ij->i", s, nn)[:, None] * nn
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    w = np.where(np.einsum("ij,ij->i", np.cross(nn, t), acc_t[ident]) < 0, -1.0, 1.0)
    nf = len(uv)
    return TangentFrame(uv, nn.reshape(nf, 3, 3), t.reshape(nf, 3, 3), w.reshape(nf, 3))


def encode_tangent(normals, T, N, w):
    """Object-space unit normals -> tangent-space (inverse of :func:`decode_tangent`). (n, 3)."""
    B = w[:, None] * np.cross(N, T)
    basis = np.stack([T, B, N], axis=2)  # columns T, B, N
    t = np.linalg.solve(basis, normals[..., None])[..., 0]
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def decode_tangent(t, T, N, w):
    """Tangent-space normals -> object space, as the viewer does. (n, 3) float64, unit."""
    B = w[:, None] * np.cross(N, T)
    n = t[:, 0:1] * T + t[:, 1:2] * B + t[:, 2:3] * N
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def read_glb_frame(path):
    """The tangent frame of a GLB's meshes (every triangle primitive), read with pipeline.gltf.

    UVs come back in the OpenGL origin (pipeline.gltf converts glTF's ``v' = 1 - v``).

    Returns
    -------
    TangentFrame
    """
    from pipeline.asset.gltf import read_glb

    uvs, normals, tangents, signs = [], [], [], []
    for prim in read_glb(path):
        if prim.tangents is None or prim.uvs is None or prim.normals is None:
            raise ValueError(f"{path}: a primitive lacks TANGENT, NORMAL or TEXCOORD_0")
        f = prim.faces
        uvs.append(prim.uvs.astype(np.float64)[f])
        normals.append(prim.normals.astype(np.float64)[f])
        tangents.append(prim.tangents[:, :3].astype(np.float64)[f])
        signs.append(prim.tangents[:, 3].astype(np.float64)[f])
    return TangentFrame(np.concatenate(uvs), np.concatenate(normals), np.concatenate(tangents), np.concatenate(signs))


def _stats(values, prefix, percentiles=(50, 99)):
    values = values[np.isfinite(values)]
    out = {f"{prefix}_n": int(values.size)}
    if not values.size:
        return out
    out[f"{prefix}_mean"] = float(values.mean())
    for q in percentiles:
        out[f"{prefix}_p{q}"] = float(np.percentile(values, q))
    out[f"{prefix}_max"] = float(values.max())
    return out


def angle_deg(a, b):
    """Angle between unit vectors, degrees, (n,); robust near 0 (atan2 of |a x b| and a.b)."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b)))


def accuracy(truth, height=None, normals=None, missed=None):
    """Errors of a tool's per-texel results at the ground truth's texels.

    Parameters
    ----------
    truth : TexelTruth
    height : (n,) float, optional — the tool's height at ``truth.texels`` (NaN = no value)
    normals : (n, 3) float, optional — the tool's decoded object-space unit normals there
    missed : (n,) bool, optional — texels the tool reports (or is found) to have missed

    Returns
    -------
    dict — ``height_err_*`` (vs the exact ray cast), ``height_err_analytic_*``, ``normal_err_deg_*``
    (vs the analytic normal, else the high-poly's vertex normals), ``miss_rate``, ``texels``
    """
    out = {"texels": int(len(truth.texels)), "truth_misses": int((~truth.hit).sum())}
    keep = truth.hit.copy()
    if missed is not None:
        out["misses"] = int(np.count_nonzero(missed))
        out["miss_rate"] = float(np.count_nonzero(missed) / max(len(truth.texels), 1))
        keep &= ~missed
    if height is not None:
        err = np.where(keep, np.abs(height - truth.h_mesh), np.nan)
        out.update(_stats(err, "height_err", (50, 99)))
        if truth.h_analytic is not None:
            out.update(
                _stats(np.where(keep, np.abs(height - truth.h_analytic), np.nan), "height_err_analytic", (50, 99))
            )
    if normals is not None:
        reference = truth.n_analytic if truth.n_analytic is not None else truth.n_mesh
        out["normal_reference"] = "analytic" if truth.n_analytic is not None else "high vertex normals"
        err = np.where(keep, angle_deg(normals, reference), np.nan)
        out.update(_stats(err, "normal_err_deg", (50, 99)))
    return out


def reference_accuracy(truth):
    """What a perfect baker of the triangle mesh would score: ``h_mesh`` and the high-poly's
    interpolated vertex normals, judged against the analytic surface (bumped spheres only)."""
    if truth.h_analytic is None:
        return {}
    out = _stats(np.abs(truth.h_mesh - truth.h_analytic), "height_err_analytic", (50, 99))
    out.update(_stats(angle_deg(truth.n_mesh, truth.n_analytic), "normal_err_deg", (50, 99)))
    return out
