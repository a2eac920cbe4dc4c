"""three.js: one self-contained HTML page that renders the asset with our techniques.

Everything is inside the file: three.js (the npm package ``three``, installed by tools/setup.sh
into tools/node_modules; its two ES modules inlined as ``data:`` URLs in an import map), the GLB
(base64), the maps as half-float mip chains, the cone map, and our shaders: shaders/web/*.glsl plus the desktop
viewer's parallax.glsl, lod.glsl, shadow.glsl and common/{color,tbn,lighting}.glsl inlined as they
are, patched into a MeshStandardMaterial by onBeforeCompile (three's GLTFLoader would map
``normalTexture`` only). The page's camera, light and framing are those of ``parallax render``;
URL parameters ``?technique=pom&angle=60&azimuth=0&size=256`` give exactly the view of
``parallax render ASSET --technique pom --angle 60 --azimuth 0 --size 256`` (shaders/web/viewer.js).

Texture rows are written bottom first (GL's t = 0 row), so the page uploads them as they are; the
mip levels are 2 x 2 box means, as glGenerateMipmap makes them for the desktop viewer.
"""

import base64
import json
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pipeline.errors import UserError
from pipeline.export.source import AssetSource

ENGINE = "three"
#: technique -> shader defines, as viewer/techniques.py (the menu's order)
TECHNIQUES = {
    "normal": [],
    "parallax": ["USE_PARALLAX_OFFSET"],
    "steep": ["USE_STEEP"],
    "pom": ["USE_POM", "USE_ADAPTIVE_LAYERS"],
    "relief": ["USE_RELIEF", "USE_ADAPTIVE_LAYERS"],
    "cone": ["USE_CONE"],
}
#: the desktop viewer's RenderSettings defaults (viewer/settings.py), which `parallax render` uses
SETTINGS = {
    "min_layers": 8,
    "max_layers": 32,
    "refine_steps": 5,
    "light_polar_deg": 50.0,
    "light_azimuth_deg": 30.0,
    "light_distance": 3.0,
    "ambient": 0.12,
    "specular": 0.35,
    "shininess": 48.0,
    "search_anisotropy": 1.0,
    "cone_steps": 32,
    "cone_refine_steps": 8,
    "cone_tolerance": 0.5,
    "cone_skip": 8.0,
    "shadow_strength": 0.85,
    "shadow_samples": 16,
    "shadow_softness_deg": 4.0,
    "lod_fade_start": 3.0,
    "lod_fade_end": 5.0,
}
BACKGROUND = (0.08, 0.08, 0.09)  # viewer/renderer.py BACKGROUND (display values)
DEFAULT_ALBEDO = 0.75  # viewer/maps.py: sRGB grey of an asset without a colour texture
FRAGMENT_LIBRARY = (
    "common/color.glsl",
    "common/tbn.glsl",
    "common/lighting.glsl",
    "parallax.glsl",
    "lod.glsl",
    "shadow.glsl",
    "web/parallax_fragment.glsl",
)
VERTEX_LIBRARY = ("common/tbn.glsl", "web/parallax_vertex.glsl")
_INCLUDE = re.compile(r'^\s*#\s*include\s+"[^"]+"\s*$', re.M)


def shader_dir() -> Path:
    """The shader sources (``PARALLAX_SHADER_DIR`` or the checkout's ``shaders/``)."""
    return Path(os.environ.get("PARALLAX_SHADER_DIR") or Path(__file__).resolve().parents[2] / "shaders")


def three_dir() -> Path:
    """three.js's ``build/`` folder: ``PARALLAX_THREE_DIR`` or tools/node_modules/three/build."""
    return Path(
        os.environ.get("PARALLAX_THREE_DIR")
        or Path(__file__).resolve().parents[2] / "tools" / "node_modules" / "three" / "build"
    )


def glsl_library(files: Sequence[str]) -> str:
    """The shader files concatenated in order, their ``#include`` lines dropped (the list holds
    every include, in dependency order)."""
    root = shader_dir()
    parts = []
    for name in files:
        text = (root / name).read_text(encoding="utf-8")
        parts.append(f"// ---- {name} ----\n" + _INCLUDE.sub("", text))
    return "\n".join(parts)


def three_import_map() -> dict:
    """An import map: ``three`` -> three.module.js and ``three/core`` -> three.core.js, both as
    ``data:`` URLs (the module's relative import of the core renamed to the bare ``three/core``,
    which a ``data:`` module can resolve only through the map)."""
    build = three_dir()
    core_path, module_path = build / "three.core.js", build / "three.module.js"
    if not core_path.is_file() or not module_path.is_file():
        raise UserError("three.js is not installed: run tools/setup.sh (npm install in tools/)", build)
    module = module_path.read_text(encoding="utf-8")
    if module.count("'./three.core.js'") < 1:
        raise UserError("three.module.js does not import './three.core.js': unknown three.js layout", module_path)
    module = module.replace("'./three.core.js'", "'three/core'")
    url = "data:text/javascript;base64,"
    return {
        "imports": {
            "three": url + base64.b64encode(module.encode("utf-8")).decode("ascii"),
            "three/core": url + base64.b64encode(core_path.read_bytes()).decode("ascii"),
        }
    }


def three_version() -> str:
    package = three_dir().parent / "package.json"
    try:
        return json.loads(package.read_text(encoding="utf-8"))["version"]
    except (OSError, ValueError, KeyError):
        return "unknown"


def mip_levels(pixels: np.ndarray, mipmaps: bool = True) -> list:
    """GL-ready levels of a (h, w, c) float map (row 0 = top): rows flipped to bottom first, 2 x 2
    box means down to 1 x 1, each as little-endian float16 bytes.

    Returns
    -------
    list of dict(width, height, data: base64 str), level 0 first
    """
    level = np.ascontiguousarray(pixels[::-1], np.float32)
    out = []
    while True:
        h, w = level.shape[:2]
        out.append(
            {"width": int(w), "height": int(h), "data": base64.b64encode(level.astype("<f2").tobytes()).decode("ascii")}
        )
        if not mipmaps or (h == 1 and w == 1):
            return out
        nh, nw = max(h // 2, 1), max(w // 2, 1)
        cut = level[: nh * 2 if h > 1 else 1, : nw * 2 if w > 1 else 1]
        level = cut.reshape(nh, cut.shape[0] // nh, nw, cut.shape[1] // nw, -1).mean(axis=(1, 3))


def cone_pixels(asset: AssetSource, depth: np.ndarray) -> np.ndarray:
    """(h, w, 2): depth and the cone value e = sqrt(ratio) min-filtered over 3 x 3 texels, as the
    desktop viewer builds its cone texture (viewer/conemap.py): the asset's cone.png, or baked."""
    from scipy.ndimage import minimum_filter

    from pipeline.asset.cone_png import read_cone_png
    from pipeline.geometry.cone import encode_cone, relaxed_cone_map

    e = None
    if "cone" in asset.manifest.get("files", {}) and os.path.isfile(asset.path("cone")):
        ratios = read_cone_png(asset.path("cone"))
        if ratios.shape == depth.shape:
            e = np.sqrt(np.clip(ratios, 0.0, 1.0)).astype(np.float32)
    if e is None:
        e = encode_cone(relaxed_cone_map(depth, tile=False)).astype(np.float32)
    e = minimum_filter(e, size=3, mode="nearest")
    return np.stack([depth, e], axis=-1)


def page_data(asset: AssetSource) -> dict:
    """Everything the page script reads (the JSON inside the page)."""
    depth = asset.depth_u16.astype(np.float32) / np.float32(65535.0)
    normal = asset.normal_gl_u16.astype(np.float32) / np.float32(65535.0)
    grey = DEFAULT_ALBEDO / 12.92 if DEFAULT_ALBEDO <= 0.04045 else ((DEFAULT_ALBEDO + 0.055) / 1.055) ** 2.4
    albedo = np.full((1, 1, 3), grey, np.float32)
    with open(asset.path("mesh"), "rb") as f:
        glb = base64.b64encode(f.read()).decode("ascii")
    textures = {
        "albedo": {"channels": 3, "repeat": False, "levels": mip_levels(albedo)},
        "normal": {"channels": 3, "repeat": False, "levels": mip_levels(normal)},
        "depth": {"channels": 1, "repeat": False, "levels": mip_levels(depth[:, :, None])},
        "cone": {"channels": 2, "repeat": False, "levels": mip_levels(cone_pixels(asset, depth), mipmaps=False)},
    }
    return {
        "name": asset.name,
        "glb": glb,
        "textures": textures,
        "height_scale": asset.height_scale_uv,
        "reference_depth": asset.depth_of_zero_height,
        "green_sign": 1.0,
        "settings": SETTINGS,
        "background": list(BACKGROUND),
        "techniques": TECHNIQUES,
        "default_technique": "pom",
        "three_version": three_version(),
        "glsl": {"vertex": glsl_library(VERTEX_LIBRARY), "fragment": glsl_library(FRAGMENT_LIBRARY)},
    }


def write(asset: AssetSource, out: str) -> dict:
    """Write ``<name>.html`` into ``out``; returns ``files`` and ``settings``."""
    root = shader_dir() / "web"
    data = page_data(asset)
    # "</" inside the JSON would end the <script> element: escape it (JSON allows "<\/")
    text = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    page = (root / "page.html").read_text(encoding="utf-8")
    viewer = (root / "viewer.js").read_text(encoding="utf-8")
    imports = json.dumps(three_import_map(), separators=(",", ":"))
    html = page.replace("__TITLE__", asset.name).replace("__VIEWER__", viewer).replace("__IMPORTS__", imports)
    html = html.replace("__DATA__", text)
    name = f"{asset.name}.html"
    with open(os.path.join(out, name), "w", encoding="utf-8") as f:
        f.write(html)
    return {
        "files": {name: "html"},
        "settings": {
            "three": data["three_version"],
            "height_scale": asset.height_scale_uv,
            "techniques": list(TECHNIQUES),
        },
    }
