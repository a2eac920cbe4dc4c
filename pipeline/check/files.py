"""Checks of the folder and its files: the manifest, every listed file's presence, confinement,
size and hash, every map's header and a full decode (docs/CHECKS.md).
"""

from pipeline.asset.files import file_sha256
from pipeline.asset.folder import KNOWN_VERSIONS, AssetFolder, ManifestError
from pipeline.check.asset import EXPECTED_FORMAT, FILE_KEYS, MANIFEST, OPTIONAL_FILE_KEYS, CheckedAsset
from pipeline.check.config import CheckConfig
from pipeline.check.results import CheckResult, NotRun, make_result, one_line
from pipeline.conventions import SCHEMA
from pipeline.errors import UserError

_MANIFEST_ADVICE = {
    "schema": "this is not a parallax asset folder, or it was written by another tool",
    "version": "upgrade parallax, or re-bake the asset with this version",
}


def check_manifest(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """``asset.json`` exists, parses, has schema ``parallax-asset`` at a known version and the keys
    every other check reads (resolution, padding, conventions.normal_y, height, parallax, stats, files).

    On success the asset's ``source`` is set: every later check reads the folder through it.
    """
    name, advice = "manifest", "re-bake with `parallax bake`, or restore asset.json from the bake"
    threshold = f"{SCHEMA} v{'/'.join(map(str, KNOWN_VERSIONS))}"
    try:
        source = AssetFolder(asset.folder, complete=True)
    except ManifestError as exc:
        measured = exc.found or ""
        return make_result(
            name,
            False,
            f"{MANIFEST}: {exc.message}",
            measured,
            threshold if measured else "",
            _MANIFEST_ADVICE.get(exc.kind, advice),
            MANIFEST,
        )
    manifest = source.manifest
    asset.source = source
    return make_result(
        name,
        True,
        f"{MANIFEST}: {SCHEMA} version {manifest['version']}, asset {manifest.get('name')!r}",
        f"{SCHEMA} v{manifest['version']}",
        threshold,
        advice,
        MANIFEST,
    )


def check_files(asset: CheckedAsset, config: CheckConfig) -> list:
    """Every file the manifest lists exists, inside the folder (relative, no ``..`` or symlink out of
    it: such a file is neither opened nor hashed), with the recorded size and SHA-256.
    """
    manifest = asset.need_manifest()
    results = []
    advice = (
        "a file was edited, truncated or replaced after the bake: re-bake, or restore the folder "
        "as one unit (never edit single maps)"
    )
    for key in FILE_KEYS + tuple(k for k in OPTIONAL_FILE_KEYS if k in manifest["files"]):
        entry = manifest["files"][key]
        rel = entry["path"]
        try:
            path = asset.source.file_path(key)
        except UserError as exc:
            asset.broken[key] = one_line(exc.message)
            results.append(
                make_result(
                    "files",
                    False,
                    f"{rel}: {asset.broken[key]}",
                    file=rel,
                    advice="file paths in asset.json must be relative names inside the folder",
                )
            )
            continue
        if not path.is_file():
            asset.broken[key] = "missing"
            results.append(
                make_result("files", False, f"{rel}: listed in {MANIFEST} but missing", file=rel, advice=advice)
            )
            continue
        size, digest = path.stat().st_size, file_sha256(path)
        problems = []
        if entry.get("bytes") != size:
            problems.append(f"size is {size} bytes, {MANIFEST} says {entry.get('bytes')}")
        if entry.get("sha256") != digest:
            problems.append(f"SHA-256 {digest[:12]}... does not match {MANIFEST} ({str(entry.get('sha256'))[:12]}...)")
        results.append(
            make_result(
                "files",
                not problems,
                f"{rel}: " + ("; ".join(problems) if problems else f"{size} bytes, SHA-256 matches"),
                measured=f"{digest[:12]}",
                threshold=f"{str(entry.get('sha256'))[:12]}",
                advice=advice,
                file=rel,
                value=size,
                details={"sha256": digest, "bytes": size},
            )
        )
    if manifest.get("mesh") != manifest["files"]["mesh"]["path"]:
        results.append(
            make_result(
                "files",
                False,
                f"{MANIFEST}: mesh is {manifest.get('mesh')!r} but "
                f"files.mesh.path is {manifest['files']['mesh']['path']!r}",
                advice=advice,
                file=MANIFEST,
            )
        )
    return results


def check_formats(asset: CheckedAsset, config: CheckConfig) -> list:
    """Every map's header: width x height = the manifest's resolution; channels, bit depth and format
    as ASSET_FORMAT.md prescribes and as its ``files`` entry records.
    """
    from pipeline.asset.images import image_info

    manifest = asset.need_manifest()
    w, h = asset.resolution
    results = []
    for key in asset.map_keys():
        channels, bits, fmt = EXPECTED_FORMAT[key]
        rel = asset.file_name(key)
        if key in asset.broken:
            results.append(CheckResult("formats", "skip", f"{rel}: not checked ({asset.broken[key]})", file=rel))
            continue
        try:
            info = image_info(asset.file_path(key))
        except UserError as exc:
            asset.broken[key] = one_line(exc.message)
            results.append(
                make_result(
                    "formats",
                    False,
                    f"{rel}: cannot read the image header ({asset.broken[key]})",
                    advice="the file is not a readable image: re-bake",
                    file=rel,
                )
            )
            continue
        entry = manifest["files"][key]
        got_fmt = "exr" if info.format == "openexr" else info.format
        measured = f"{info.width}x{info.height} {info.channels}ch {info.bits}-bit {got_fmt}"
        threshold = f"{w}x{h} {channels}ch {bits}-bit {fmt}"
        problems = []
        if (info.width, info.height) != (w, h):
            problems.append(f"is {info.width}x{info.height}, the manifest's resolution is {w}x{h}")
        if info.channels != channels:
            problems.append(f"has {info.channels} channels, expected {channels}")
        if info.bits != bits:
            problems.append(f"is {info.bits}-bit, expected {bits}-bit")
        if got_fmt != fmt:
            problems.append(f"is {got_fmt}, expected {fmt}")
        if info.palette:
            problems.append("is palettised")
        recorded = {k: entry.get(k) for k in ("width", "height", "channels", "bits")}
        actual = {"width": info.width, "height": info.height, "channels": info.channels, "bits": info.bits}
        wrong = [f"{k} {recorded[k]} (file: {actual[k]})" for k in recorded if recorded[k] != actual[k]]
        if wrong:
            problems.append(f"{MANIFEST} records {', '.join(wrong)}")
        if problems:
            asset.broken.setdefault(key, "; ".join(problems))
        results.append(
            make_result(
                "formats",
                not problems,
                f"{rel}: " + ("; ".join(problems) or measured),
                measured,
                threshold,
                "re-bake: maps must all have the manifest's resolution and "
                "the bit depth of ASSET_FORMAT.md (16-bit normal/depth, float EXR height)",
                rel,
            )
        )
    return results


def check_decode(asset: CheckedAsset, config: CheckConfig) -> list:
    """Every map decodes completely (a truncated or corrupt PNG/EXR fails here)."""
    results = []
    for key in asset.map_keys():
        rel = asset.file_name(key)
        if key in asset.broken:
            results.append(CheckResult("decode", "skip", f"{rel}: not decoded ({asset.broken[key]})", file=rel))
            continue
        try:
            for _band in asset.bands(key):
                pass  # every band decodes, one at a time
        except NotRun as exc:
            results.append(
                make_result(
                    "decode",
                    False,
                    f"{rel}: cannot be decoded: {asset.broken.get(key, exc)}",
                    advice="the file is truncated or corrupt: re-bake",
                    file=rel,
                )
            )
            continue
        w, h = asset.resolution
        shape = f"{w}x{h}x{EXPECTED_FORMAT[key][0]}"
        results.append(make_result("decode", True, f"{rel}: {shape} decoded", file=rel))
    return results
