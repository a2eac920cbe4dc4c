"""Checks of the GLB's mesh data and material: tangents (unit, orthogonal, |w| = 1, and equal to
MikkTSpace regenerated from the GLB), UVs in [0, 1], and the embedded textures and parallax extras
matching the baked maps (docs/CHECKS.md).
"""

import math
import tempfile
from pathlib import Path

import numpy as np

from pipeline.check.asset import EXPECTED_FORMAT, MANIFEST, CheckedAsset
from pipeline.check.config import QUANTUM_16, CheckConfig
from pipeline.check.results import CheckResult, NotRun, fmt, make_result, one_line
from pipeline.check.structure import glb_primitives
from pipeline.errors import UserError


def _mesh_arrays(asset):
    prims = glb_primitives(asset.glb())
    if not prims:
        raise NotRun(f"{asset.file_name('mesh')} has no readable triangle primitives (see 'glb_structure')")
    return prims


def check_glb_tangents(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """Every primitive has a TANGENT attribute with unit xyz, xyz orthogonal to NORMAL, and |w| = 1."""
    rel = asset.file_name("mesh")
    advice = (
        "the GLB's tangents are missing or broken: re-bake (parallax writes MikkTSpace tangents); "
        "a tool that re-exported the GLB may have dropped or zeroed them"
    )
    problems, worst = [], {"unit": 0.0, "ortho": 0.0, "w": 0.0}
    for prim in _mesh_arrays(asset):
        attrs, where = prim["attributes"], prim["where"]
        if "TANGENT" not in attrs or "NORMAL" not in attrs:
            problems.append(f"{where} has no {'TANGENT' if 'TANGENT' not in attrs else 'NORMAL'} attribute")
            continue
        t = attrs["TANGENT"].astype(np.float64)
        nrm = attrs["NORMAL"].astype(np.float64)
        if t.shape[1] != 4 or len(t) != len(nrm):
            problems.append(f"{where} TANGENT has shape {t.shape}, expected ({len(nrm)}, 4)")
            continue
        tl = np.linalg.norm(t[:, :3], axis=1)
        nl = np.linalg.norm(nrm, axis=1)
        unit = np.abs(tl - 1.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            ortho = np.abs((t[:, :3] * nrm).sum(axis=1)) / (tl * nl)
        ortho = np.where(np.isfinite(ortho), ortho, np.inf)
        werr = np.abs(np.abs(t[:, 3]) - 1.0)
        for key, err, tol, what in (
            ("unit", unit, config.tangent_unit_tolerance, "are not unit length"),
            ("ortho", ortho, config.tangent_orthogonality_tolerance, "are not orthogonal to NORMAL"),
            ("w", werr, config.tangent_w_tolerance, "have |w| != 1"),
        ):
            err = np.where(np.isfinite(err), err, np.inf)
            worst[key] = max(worst[key], float(err.max()))
            bad = int((err > tol).sum())
            if bad:
                i = int(np.argmax(err))
                problems.append(
                    f"{where}: {bad} of {len(t)} tangents {what} (worst {fmt(float(err[i]))} at vertex "
                    f"{i}: {np.round(t[i], 4).tolist()})"
                )
    msg = f"{rel}: " + (
        "; ".join(problems[:4])
        or f"TANGENT unit (err {fmt(worst['unit'])}), orthogonal to NORMAL (|cos| {fmt(worst['ortho'])}), |w| = 1"
    )
    measured = f"|T|-1 {fmt(worst['unit'])}, T.N {fmt(worst['ortho'])}, |w|-1 {fmt(worst['w'])}"
    threshold = (
        f"{fmt(config.tangent_unit_tolerance)}, {fmt(config.tangent_orthogonality_tolerance)}, "
        f"{fmt(config.tangent_w_tolerance)}"
    )
    return make_result(
        "glb_tangents",
        not problems,
        msg,
        measured,
        threshold,
        advice,
        rel,
        max(worst.values()),
        {"worst": worst, "problems": problems},
    )


def check_glb_uvs(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """TEXCOORD_0 is present, finite and within [0, 1] (the baked maps cover exactly that square)."""
    rel = asset.file_name("mesh")
    tol = config.uv_tolerance
    problems, lo, hi = [], math.inf, -math.inf
    for prim in _mesh_arrays(asset):
        uv = prim["attributes"].get("TEXCOORD_0")
        if uv is None:
            problems.append(f"{prim['where']} has no TEXCOORD_0")
            continue
        uv = uv.astype(np.float64)
        if not np.isfinite(uv).all():
            problems.append(f"{prim['where']}: {int((~np.isfinite(uv)).any(axis=1).sum())} UVs are NaN or Inf")
            continue
        lo, hi = min(lo, float(uv.min())), max(hi, float(uv.max()))
        bad = int(((uv < -tol) | (uv > 1 + tol)).any(axis=1).sum())
        if bad:
            problems.append(
                f"{prim['where']}: {bad} of {len(uv)} UVs outside [0, 1] (range "
                f"[{fmt(float(uv.min()))}, {fmt(float(uv.max()))}])"
            )
    msg = f"{rel}: " + ("; ".join(problems) or f"UVs within [{fmt(lo)}, {fmt(hi)}]")
    return make_result(
        "glb_uvs",
        not problems,
        msg,
        f"[{fmt(lo)}, {fmt(hi)}]",
        f"[0, 1] +- {fmt(tol)}",
        "UVs outside [0, 1] sample wrapped texels the bake never wrote: re-unwrap the low-poly "
        "(--unwrap force) or fix its UVs",
        rel,
        None,
        {"min": lo, "max": hi},
    )


def check_glb_tangents_regenerated(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """The stored tangents agree with ``pipeline.tangents.generate_tangents`` run on the GLB's own
    positions, normals, UVs and faces: same handedness w, angle <= ``tangent_max_angle_deg``.
    """
    rel = asset.file_name("mesh")
    try:
        from pipeline.asset.gltf import read_glb
        from pipeline.geometry.tangents import generate_tangents
    except ImportError as exc:
        raise NotRun(f"pipeline.gltf / pipeline.tangents are not available ({exc})") from None
    if asset.glb().problems:
        raise NotRun(f"{rel} is not structurally valid (see 'glb_structure')")
    try:
        prims = read_glb(asset.file_path("mesh"))
    except UserError as exc:
        return make_result(
            "glb_tangents_regenerated",
            False,
            f"{rel}: cannot be read ({one_line(exc.message)})",
            file=rel,
            advice="re-bake",
        )
    worst_angle, w_bad, total, problems = 0.0, 0, 0, []
    for i, prim in enumerate(prims):
        attrs = _prim_attributes(prim)
        needed = ("POSITION", "NORMAL", "TEXCOORD_0", "TANGENT")
        if any(attrs.get(k) is None for k in needed) or _prim_faces(prim) is None:
            problems.append(f"primitive {i} lacks {', '.join(k for k in needed if attrs.get(k) is None) or 'indices'}")
            continue
        stored = np.asarray(attrs["TANGENT"], np.float64)
        mesh = generate_tangents(
            np.asarray(attrs["POSITION"], np.float64),
            np.asarray(attrs["NORMAL"], np.float64),
            np.asarray(attrs["TEXCOORD_0"], np.float64),
            _prim_faces(prim),
        )
        regen = np.asarray(mesh.tangents, np.float64)
        src = getattr(mesh, "source_index", None)
        ref = stored[np.asarray(src, np.int64)] if src is not None else stored
        if len(ref) != len(regen):
            problems.append(f"primitive {i}: {len(regen)} regenerated tangents for {len(ref)} vertices")
            continue
        cos = (ref[:, :3] * regen[:, :3]).sum(axis=1) / np.maximum(
            np.linalg.norm(ref[:, :3], axis=1) * np.linalg.norm(regen[:, :3], axis=1), 1e-30
        )
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        angle = np.where(np.isfinite(angle), angle, 180.0)
        wrong_w = np.sign(ref[:, 3]) != np.sign(regen[:, 3])
        total += len(ref)
        w_bad += int(wrong_w.sum())
        worst_angle = max(worst_angle, float(angle.max()) if len(angle) else 0.0)
        n_bad = int((angle > config.tangent_max_angle_deg).sum())
        if n_bad:
            j = int(np.argmax(angle))
            problems.append(
                f"primitive {i}: {n_bad} of {len(ref)} tangents differ from the regenerated ones by "
                f"more than {fmt(config.tangent_max_angle_deg)} deg (worst {angle[j]:.2f} deg at "
                f"vertex {j})"
            )
        if wrong_w.any():
            problems.append(
                f"primitive {i}: {int(wrong_w.sum())} of {len(ref)} tangents have the opposite handedness w"
            )
    msg = f"{rel}: " + (
        "; ".join(problems[:4]) or f"{total} tangents agree with pipeline.tangents within {worst_angle:.3f} deg"
    )
    return make_result(
        "glb_tangents_regenerated",
        not problems,
        msg,
        f"{worst_angle:.3f} deg",
        f"<= {fmt(config.tangent_max_angle_deg)} deg",
        "the stored tangent frame is not the MikkTSpace frame the normal map was baked in, so "
        "lighting will be wrong: re-bake, and do not let other tools recompute tangents",
        rel,
        worst_angle,
        {"vertices": total, "w_mismatch": w_bad},
    )


def _prim_attributes(prim):
    """POSITION, NORMAL, TEXCOORD_0 (v up) and TANGENT of a ``pipeline.gltf.Primitive``."""
    return {"POSITION": prim.positions, "NORMAL": prim.normals, "TEXCOORD_0": prim.uvs, "TANGENT": prim.tangents}


def _prim_faces(prim):
    return None if prim.faces is None else np.asarray(prim.faces, np.int64).reshape(-1, 3)


def check_glb_material(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """The GLB's material carries the baked maps and parallax settings: ``normalTexture``'s RGB
    decodes to ``normal.png``'s pixels, the depth ``extras.parallax`` points at (``depthIn =
    "normalTexture.alpha"``: the normal texture's alpha; older files: a depth texture index) decodes
    to ``depth.png``'s pixels, and the extras record the manifest's ``height_scale_uv``,
    ``height_min`` and ``height_max``.
    """
    rel = asset.file_name("mesh")
    glb = asset.glb()
    if glb.gltf is None:
        raise NotRun(f"{rel} is not readable glTF (see 'glb_structure')")
    manifest = asset.manifest
    gltf, problems = glb.gltf, []
    materials = gltf.get("materials") or []
    if not materials:
        problems.append("has no material")
    else:
        mat = materials[0]
        extras = (mat.get("extras") or {}).get("parallax")
        if not isinstance(extras, dict):
            problems.append("materials[0].extras.parallax is missing")
            extras = {}
        for key, want in (
            ("height_scale_uv", manifest["parallax"]["height_scale_uv"]),
            ("height_min", manifest["height"]["min"]),
            ("height_max", manifest["height"]["max"]),
        ):
            got = extras.get(key)
            if not isinstance(got, (int, float)) or abs(got - want) > 1e-6 * max(1.0, abs(want)):
                problems.append(f"extras.parallax.{key} is {got!r}, {MANIFEST} says {want!r}")
        normal_index = (mat.get("normalTexture") or {}).get("index")
        slots = [("normalTexture", normal_index, "normal", slice(0, 3))]
        if extras.get("depthIn") == "normalTexture.alpha":  # the normal_depth pack (docs/ASSET_FORMAT.md)
            slots.append(("normalTexture alpha (extras.parallax.depthIn)", normal_index, "depth", slice(3, 4)))
        else:
            slots.append(("extras.parallax depth texture", _depth_texture_index(extras, gltf), "depth", slice(None)))
        for label, tex_index, key, channels in slots:
            problem = _compare_embedded(asset, glb, tex_index, key, channels)
            if problem:
                problems.append(f"{label} {problem}")
    msg = f"{rel}: " + ("; ".join(problems) or "normal and depth textures and parallax extras match the asset")
    return make_result(
        "glb_material",
        not problems,
        msg,
        f"{len(problems)} problem(s)",
        "0",
        "the GLB is stale (from another bake) or was re-exported without parallax's material: re-bake",
        rel,
        len(problems),
    )


def _depth_texture_index(extras, gltf):
    """The depth texture named by ``extras.parallax``: an index, ``{"index": i}``, or a texture /
    image name (``pipeline.gltf.write_glb`` names each texture after its image).
    """
    textures = gltf.get("textures") or []
    images = gltf.get("images") or []
    for key in ("depthTexture", "depth_texture", "depth_texture_index"):
        value = extras.get(key)
        if isinstance(value, dict):
            value = value.get("index")
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, str):
            for i, tex in enumerate(textures):
                src = tex.get("source")
                image_name = images[src].get("name") if isinstance(src, int) and 0 <= src < len(images) else None
                if value in (tex.get("name"), image_name):
                    return i
            return f"named {value!r} (no such texture)"
    return None


def _compare_embedded(asset, glb, tex_index, key, channels=slice(None)):
    from pipeline.asset.images import read_image_rows

    gltf = glb.gltf
    textures, images, views = gltf.get("textures") or [], gltf.get("images") or [], gltf.get("bufferViews") or []
    if isinstance(tex_index, str):
        return f"is {tex_index}"
    if not isinstance(tex_index, int) or not 0 <= tex_index < len(textures):
        return f"is missing (texture index {tex_index!r})"
    src = textures[tex_index].get("source")
    if not isinstance(src, int) or not 0 <= src < len(images) or "bufferView" not in images[src]:
        return f"has no embedded image (source {src!r})"
    try:
        view = views[images[src]["bufferView"]]
        start = view.get("byteOffset", 0)
        data = memoryview(glb.binary)[start : start + view["byteLength"]]  # no copy of a large image
    except (IndexError, KeyError, TypeError):
        return "points at a missing bufferView"
    if key in asset.broken:
        return f"not compared ({asset.unusable(key)})"
    w, h = asset.resolution
    want = (h, w, EXPECTED_FORMAT[key][0])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "embedded.png"
        path.write_bytes(data)
        del data
        try:
            embedded = read_image_rows(path, asset.band_rows)
        except UserError as exc:
            return f"does not decode ({one_line(exc.message)})"
        try:
            eh, ew, ec = embedded.shape
            if channels != slice(None):
                if ec < (channels.stop or 0):
                    return f"has {ec} channel(s), no channel {channels.stop - 1} for {asset.file_name(key)}"
                ec = len(range(ec)[channels])
            if (eh, ew, ec) != want:
                return f"is {ew}x{eh}x{ec}, {asset.file_name(key)} is {want[1]}x{want[0]}x{want[2]}"
            worst = []
            pixels = iter(embedded)
            try:
                for band in asset.bands(key):
                    try:
                        _, block = next(pixels)
                    except UserError as exc:
                        return f"does not decode ({one_line(exc.message)})"
                    worst.append(np.abs(block[:, :, channels] - band.maps[0]).max())
            except NotRun as exc:
                return f"not compared ({exc})"
        finally:
            embedded.close()
    diff = float(np.max(worst))  # np.max: a NaN anywhere is the result, as over the whole map
    if diff > 0.5 * QUANTUM_16:
        return f"differs from {asset.file_name(key)} by up to {diff * 65535:.0f} 16-bit steps"
    return None
