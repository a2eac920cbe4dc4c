"""Benchmark cases: deterministic high/low mesh pairs written once under ``bench/results/cases/``.

Every tool bakes the same two files per case: a high-poly (binary PLY, or the shared OBJ) and a
low-poly OBJ carrying its UVs (``vt``) and its smooth normals (``vn``) explicitly, so that no tool
unwraps or computes normals of its own. All coordinates are float32 values (written with 9
significant digits, which round-trips float32 exactly), so the float64 ground truth sees exactly
the geometry that the float32 tools see.

Cases
-----
sphere
    The analytic bumped sphere: ``trimesh.creation.icosphere(6)`` (81,920 faces) with each unit
    vertex ``u`` moved to ``r(u) * u``, ``r(u) = 1 + 0.05 * sin(8 u_x) sin(8 u_y) sin(8 u_z)``;
    low = ``icosphere(2)`` (320 faces, radius 1) unwrapped by xatlas, normals ``vn = u`` (radial).
bumpy_cube
    The shared ``bumpy-cube.obj`` (39,936 faces) onto the shared ``cube.obj`` scaled by 4.16
    (faces at +-2.08), its own cross-layout UVs, angle-weighted smooth normals.
sphere1m
    The scale case: ``icosphere(8)`` (1,310,720 faces) bumped by
    ``r(u) = 1 + 0.03 * sin(16 u_x) sin(16 u_y) sin(16 u_z)`` onto the same low as ``sphere``.
"""

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from bench import ground_truth

# the mesh types and readers live in bench.meshes (ground_truth reads them too); named here as well
# because run.py and meshlab_peer.py reach them as cases.<name>
from bench.meshes import LowMesh, _f32, read_high, read_obj_low, smooth_normals, write_obj_low, write_ply  # noqa: F401
from pipeline.asset.files import atomic_path, file_sha256

REPO_ROOT = Path(__file__).resolve().parents[1]
# the third-party data beside the checkout (development and benchmarks only; the tests use tests/data)
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"
RESULTS_DIR = REPO_ROOT / "bench" / "results"
CASES_DIR = RESULTS_DIR / "cases"


@dataclass(frozen=True)
class Bump:
    """The analytic bump ``r(u) = 1 + amplitude * sin(f u_x) sin(f u_y) sin(f u_z)`` on the unit sphere.

    Attributes
    ----------
    amplitude : float
        Object units.
    frequency : float
        Radians per object unit (``f`` above).
    subdivisions : int
        ``trimesh.creation.icosphere`` subdivision level of the high-poly.
    """

    amplitude: float
    frequency: float
    subdivisions: int


@dataclass(frozen=True)
class Case:
    """One high/low pair on disk and the ray window every tool is given.

    Attributes
    ----------
    name : str
    high, low : Path
        High-poly mesh and the low-poly OBJ (with ``vt`` and ``vn``).
    front, back : float
        Ray distances outside / inside the low surface along its normal, object units. Ours:
        ``--front/--back``; Blender: ``cage_extrusion = front``, ``max_ray_distance = front + back``.
    bump : Bump or None
        Analytic description of the high surface (None: only the exact ray cast is ground truth).
    """

    name: str
    high: Path
    low: Path
    front: float
    back: float
    bump: Optional[Bump] = None

    def to_dict(self):
        out = {
            "name": self.name,
            "high": str(self.high),
            "low": str(self.low),
            "front": self.front,
            "back": self.back,
            "bump": None if self.bump is None else vars(self.bump).copy(),
        }
        for key in ("high", "low"):
            out[key + "_sha256"] = file_sha256(getattr(self, key))
        return out


def unwrap(positions, faces):
    """xatlas charts packed for 1024² with 8 texels of padding (deterministic).

    Returns
    -------
    uvs : (nt, 2) float64 — OpenGL origin
    uv_faces : (nf, 3) int64 — same face order as ``faces``
    """
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(np.asarray(positions, np.float32), np.asarray(faces, np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution = 1024
    pack.padding = 8
    pack.bilinear = True
    atlas.generate(xatlas.ChartOptions(), pack)
    vmapping, indices, uvs = atlas[0]
    if not np.array_equal(np.asarray(vmapping)[indices], faces):
        raise RuntimeError("xatlas changed the face order")
    return np.asarray(uvs, dtype=np.float64), np.asarray(indices, dtype=np.int64)


def bumped_sphere(bump):
    """The high-poly of a :class:`Bump`.

    Returns
    -------
    vertices : (n, 3) float64 — float32-representable, ``r(u) * u``
    faces : (m, 3) int64
    """
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=bump.subdivisions, radius=1.0)
    u = np.asarray(sphere.vertices, dtype=np.float64)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = ground_truth.bump_radius(u, bump.amplitude, bump.frequency)
    return _f32(u * r[:, None]), np.asarray(sphere.faces, dtype=np.int64)


def sphere_low(subdivisions=2):
    """``icosphere(subdivisions)`` radius 1, xatlas UVs, radial normals, as a :class:`LowMesh`."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    positions = _f32(sphere.vertices)
    faces = np.asarray(sphere.faces, dtype=np.int64)
    uvs, uv_faces = unwrap(positions, faces)
    normals = positions / np.linalg.norm(positions, axis=1, keepdims=True)
    return LowMesh(positions, faces, _f32(uvs), uv_faces, _f32(normals), faces)


def cube_low(scale=4.16, cube_obj=None):
    """libigl's ``cube.obj`` scaled by ``scale``, its UVs, angle-weighted smooth normals.

    Parameters
    ----------
    scale : float
    cube_obj : path, optional
        The unit cube (default ``SHARED_DATA/meshes/cube.obj``).
    """
    cube = read_obj_low(cube_obj or SHARED_DATA / "meshes" / "cube.obj")
    positions = _f32(cube.positions * scale)
    normals = smooth_normals(positions, cube.faces)
    return LowMesh(positions, cube.faces, _f32(cube.uvs), cube.uv_faces, _f32(normals), cube.faces)


# ------------------------------------------------------------------------------------------ cases

SPHERE_BUMP = Bump(amplitude=0.05, frequency=8.0, subdivisions=6)
SPHERE1M_BUMP = Bump(amplitude=0.03, frequency=16.0, subdivisions=8)
CASE_NAMES = ("sphere", "bumpy_cube", "sphere1m")


def build_case(name, folder=None, force=False, data=None):
    """Write a case's files (once) and describe it.

    Parameters
    ----------
    name : {'sphere', 'bumpy_cube', 'sphere1m'}
    folder : path, optional
        Where the generated meshes go (default ``bench/results/cases``).
    force : bool
        Regenerate even when the files exist.
    data : path, optional
        Folder holding ``meshes/bumpy-cube.obj`` and ``meshes/cube.obj`` (default ``SHARED_DATA``).

    Returns
    -------
    Case
    """
    folder = Path(folder or CASES_DIR)
    folder.mkdir(parents=True, exist_ok=True)
    if name in ("sphere", "sphere1m"):
        bump = SPHERE_BUMP if name == "sphere" else SPHERE1M_BUMP
        high = folder / f"{name}_high.ply"
        low = folder / "sphere_low.obj"
        if force or not low.exists():
            _atomic(low, lambda p: write_obj_low(p, sphere_low(2)))
        if force or not high.exists():
            _atomic(high, lambda p: write_ply(p, *bumped_sphere(bump)))
        # heights lie in about [-0.05, 0.07]: bumps +-amplitude plus the flat faces' sagitta (0.015)
        return Case(name, high, low, front=0.15, back=0.15, bump=bump)
    if name == "bumpy_cube":
        meshes = Path(data or SHARED_DATA) / "meshes"
        high = meshes / "bumpy-cube.obj"
        if not high.exists():
            raise FileNotFoundError(f"{high}: the shared data set is missing")
        low = folder / "bumpy_cube_low.obj"
        if force or not low.exists():
            _atomic(low, lambda p: write_obj_low(p, cube_low(4.16, meshes / "cube.obj")))
        # base level just outside the low (2.082 vs 2.08), bump peaks at 4.34: heights up to ~2.3
        return Case(name, high, low, front=2.5, back=0.25)
    raise ValueError(f"unknown case {name!r}: use one of {', '.join(CASE_NAMES)}")


def ours_command(case, res, out):
    """``parallax bake`` of ``case`` at ``res`` into ``out``, quiet, with the case's ray window (the
    command every benchmark times as ours)."""
    return [
        sys.executable,
        "-m",
        "parallax.cli",
        "bake",
        str(case.high),
        "--low",
        str(case.low),
        "--out",
        str(out),
        "--resolution",
        str(res),
        "--quiet",
        "--front",
        repr(case.front),
        "--back",
        repr(case.back),
    ]


def _atomic(path, write):
    with atomic_path(path) as tmp:
        write(Path(tmp))
