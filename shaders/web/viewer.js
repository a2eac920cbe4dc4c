// The self-contained three.js page of `parallax export --engine three` (pipeline/export/three.py
// fills in the data). Camera, light and framing are those of `parallax render` (viewer/scene.py
// Scene.camera with fit=True, viewer/camera.py, Scene.light_position); the surface shading is our
// GLSL (shaders/web/*.glsl and the desktop includes) patched into a MeshStandardMaterial.
// URL parameters: technique, angle (polar, degrees), azimuth, size (a size x size canvas: exactly
// the framing of `parallax render --size`), lighting=ours|pbr, shadows=1, ui=0|1.

const DATA = JSON.parse(document.getElementById("parallax-data").textContent);
const params = new URLSearchParams(location.search);

function fail(error) {
  document.getElementById("error").textContent = "parallax page: " + (error && error.stack || error);
  document.title = "error";
  throw error;
}
window.addEventListener("error", (e) => fail(e.error || e.message));

function bytesOf(base64) {
  const text = atob(base64);
  const out = new Uint8Array(text.length);
  for (let i = 0; i < text.length; i++) out[i] = text.charCodeAt(i);
  return out;
}

// --- camera and light: numpy code of viewer/camera.py, viewer/scene.py -------------------------
const rad = (d) => d * Math.PI / 180;
function sph(polar, azimuth) {  // unit vector polar deg from +Z; azimuth 0 = towards -Y, 90 = +X
  const t = rad(polar), p = rad(azimuth);
  return [Math.sin(t) * Math.sin(p), -Math.sin(t) * Math.cos(p), Math.cos(t)];
}
const add = (a, b) => a.map((x, i) => x + b[i]);
const sub = (a, b) => a.map((x, i) => x - b[i]);
const scale = (a, s) => a.map((x) => x * s);
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const unit = (a) => scale(a, 1 / Math.hypot(...a));

function lookAt(eye, target, up) {  // rows of the view matrix (camera looks down -Z)
  const f = unit(sub(target, eye)), r = unit(cross(f, up)), u = cross(r, f);
  return [[...r, -dot(r, eye)], [...u, -dot(u, eye)], [...scale(f, -1), dot(f, eye)], [0, 0, 0, 1]];
}
function perspective(fov, aspect, near, far) {
  const f = 1 / Math.tan(rad(fov) / 2);
  return [[f / aspect, 0, 0, 0], [0, f, 0, 0], [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]];
}
const mul = (a, b) => a.map((row) => b[0].map((_, j) => row.reduce((s, x, k) => s + x * b[k][j], 0)));

function orbitCamera(bounds, polar, azimuth, aspect, zoom = 1, fovDeg = 35) {
  const { centre, radius, lo, hi } = bounds;
  const half = rad(fovDeg) / 2;
  const distance = 1.1 * radius / Math.sin(half) / zoom;
  const eye = add(centre, scale(sph(polar, azimuth), distance));
  const up = sph(polar - 90, azimuth);
  let fov = fovDeg;
  // fit=True: narrow the field of view so the bounding box fills 90 % of the frame
  const vp = mul(perspective(fovDeg, aspect, distance * 0.02, distance * 10), lookAt(eye, centre, up));
  let ndc = 0, inFront = true;
  for (const x of [lo[0], hi[0]]) for (const y of [lo[1], hi[1]]) for (const z of [lo[2], hi[2]]) {
    const c = vp.map((row) => row[0] * x + row[1] * y + row[2] * z + row[3]);
    if (!(c[3] > 0)) inFront = false;
    ndc = Math.max(ndc, Math.abs(c[0] / c[3]), Math.abs(c[1] / c[3]));
  }
  if (inFront) fov = 2 * Math.atan(Math.tan(half) * ndc / 0.9) * 180 / Math.PI;
  return { eye, target: centre, up, fov, near: distance * 0.02, far: distance * 10 };
}
function lightPosition(bounds, s) {  // light azimuth 0 = towards +v: the camera's azimuth 180
  return add(bounds.centre, scale(sph(s.light_polar_deg, s.light_azimuth_deg + 180), s.light_distance * bounds.radius));
}

// --- the GLB: one small reader for our files (POSITION, NORMAL, TEXCOORD_0, TANGENT, indices) ---
function readGlb(bytes) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  if (view.getUint32(0, true) !== 0x46546c67) throw new Error("not a GLB");
  const jsonLength = view.getUint32(12, true);
  const doc = JSON.parse(new TextDecoder().decode(bytes.subarray(20, 20 + jsonLength)));
  const binStart = 20 + jsonLength + 8;
  const accessor = (index) => {
    const acc = doc.accessors[index], bv = doc.bufferViews[acc.bufferView];
    const width = { SCALAR: 1, VEC2: 2, VEC3: 3, VEC4: 4 }[acc.type];
    const Type = { 5126: Float32Array, 5125: Uint32Array, 5123: Uint16Array }[acc.componentType];
    const size = Type.BYTES_PER_ELEMENT, stride = bv.byteStride || size * width;
    const start = binStart + (bv.byteOffset || 0) + (acc.byteOffset || 0);
    const out = new Type(acc.count * width);
    for (let i = 0; i < acc.count; i++)
      for (let k = 0; k < width; k++)
        out[i * width + k] = Type === Float32Array ? view.getFloat32(start + i * stride + k * size, true)
          : Type === Uint32Array ? view.getUint32(start + i * stride + k * size, true) : view.getUint16(start + i * stride + k * size, true);
    return out;
  };
  const prim = doc.meshes[0].primitives[0];
  const uvs = accessor(prim.attributes.TEXCOORD_0);
  for (let i = 1; i < uvs.length; i += 2) uvs[i] = 1 - uvs[i];  // glTF v' = 1 - v
  return { positions: accessor(prim.attributes.POSITION), normals: accessor(prim.attributes.NORMAL),
           uvs, tangents: accessor(prim.attributes.TANGENT), indices: accessor(prim.indices) };
}

function boundsOf(positions) {
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < positions.length; i += 3)
    for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], positions[i + k]); hi[k] = Math.max(hi[k], positions[i + k]); }
  return { lo, hi, centre: scale(add(lo, hi), 0.5), radius: Math.hypot(...sub(hi, lo)) / 2 };
}

async function main() {
  const THREE = await import("three");
  THREE.ColorManagement.enabled = false;  // our colours are what we write: no conversions anywhere
  const s = DATA.settings;
  const technique = params.get("technique") || DATA.default_technique;
  if (!DATA.techniques[technique]) throw new Error(`unknown technique ${technique}: use ${Object.keys(DATA.techniques).join(", ")}`);
  const size = params.has("size") ? parseInt(params.get("size"), 10) : 0;
  const state = { technique, polar: parseFloat(params.get("angle") ?? "45"), azimuth: parseFloat(params.get("azimuth") ?? "0"),
                  zoom: 1, lighting: params.get("lighting") === "pbr" ? 1 : 0, shadows: params.get("shadows") === "1" };

  const mesh = readGlb(bytesOf(DATA.glb));
  const bounds = boundsOf(mesh.positions);
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(mesh.positions, 3));
  geometry.setAttribute("normal", new THREE.BufferAttribute(mesh.normals, 3));
  geometry.setAttribute("uv", new THREE.BufferAttribute(mesh.uvs, 2));
  geometry.setAttribute("tangent", new THREE.BufferAttribute(mesh.tangents, 4));
  geometry.setAttribute("p_uv", new THREE.BufferAttribute(mesh.uvs, 2));
  geometry.setAttribute("p_tangent", new THREE.BufferAttribute(mesh.tangents, 4));
  geometry.setIndex(new THREE.BufferAttribute(mesh.indices, 1));

  // Textures: half-float levels made by the export (rows bottom first, as GL wants them), the
  // mip chain box-filtered like glGenerateMipmap; linear data, no colour space.
  const texture = (t) => {
    const Format = { 1: THREE.RedFormat, 2: THREE.RGFormat, 3: THREE.RGBFormat, 4: THREE.RGBAFormat }[t.channels];
    const internal = { 1: "R16F", 2: "RG16F", 3: "RGB16F", 4: "RGBA16F" }[t.channels];
    const levels = t.levels.map((l) => ({ data: new Uint16Array(bytesOf(l.data).buffer), width: l.width, height: l.height }));
    const tex = new THREE.DataTexture(levels[0].data, levels[0].width, levels[0].height, Format, THREE.HalfFloatType);
    tex.internalFormat = internal;
    if (levels.length > 1) { tex.mipmaps = levels; tex.minFilter = THREE.LinearMipmapLinearFilter; }
    else tex.minFilter = THREE.LinearFilter;
    tex.magFilter = THREE.LinearFilter;
    tex.generateMipmaps = false;
    tex.flipY = false;
    tex.unpackAlignment = 1;  // rows of 2, 4 or 6 bytes per texel are not padded
    tex.wrapS = tex.wrapT = t.repeat ? THREE.RepeatWrapping : THREE.ClampToEdgeWrapping;
    tex.colorSpace = THREE.NoColorSpace;
    tex.needsUpdate = true;
    return tex;
  };
  const maps = Object.fromEntries(Object.entries(DATA.textures).map(([k, t]) => [k, texture(t)]));

  const canvas = document.createElement("canvas");
  document.body.prepend(canvas);
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
  renderer.debug.onShaderError = (gl, program, vs, fs) => {
    const log = [vs, fs].map((sh) => gl.getShaderInfoLog(sh)).join("\n");
    fail(new Error("shader does not compile: " + log + "\n" + gl.getShaderSource(fs)));
  };
  renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
  renderer.toneMapping = THREE.NoToneMapping;
  renderer.setPixelRatio(1);
  renderer.setClearColor(new THREE.Color(...DATA.background), 1);
  const width = () => size || window.innerWidth, height = () => size || window.innerHeight;
  renderer.setSize(width(), height(), true);

  const scene = new THREE.Scene();
  const light = new THREE.PointLight(0xffffff, Math.PI, 0, 0);  // PBR only: no fall-off, like ours
  scene.add(light, new THREE.AmbientLight(0xffffff, s.ambient * Math.PI));
  const camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);

  const uniforms = {
    u_albedo_map: { value: maps.albedo }, u_normal_map: { value: maps.normal }, u_depth_map: { value: maps.depth },
    u_cone_map: { value: maps.cone || maps.depth }, u_green_sign: { value: DATA.green_sign },
    u_normal_mapping: { value: true }, u_lighting: { value: state.lighting },
    u_eye: { value: new THREE.Vector3() }, u_light: { value: new THREE.Vector3() },
    u_light_color: { value: new THREE.Vector3(1, 1, 1) }, u_ambient: { value: s.ambient },
    u_specular: { value: s.specular }, u_shininess: { value: s.shininess },
    u_height_scale: { value: DATA.height_scale }, u_reference_depth: { value: DATA.reference_depth },
    u_chart_clamp: { value: false }, u_chart_map: { value: maps.depth }, u_min_layers: { value: s.min_layers },
    u_max_layers: { value: s.max_layers }, u_refine_steps: { value: s.refine_steps },
    u_search_anisotropy: { value: s.search_anisotropy }, u_cone_steps: { value: s.cone_steps },
    u_cone_refine_steps: { value: s.cone_refine_steps }, u_cone_tolerance: { value: s.cone_tolerance },
    u_cone_skip: { value: s.cone_skip }, u_shadows: { value: state.shadows },
    u_shadow_strength: { value: s.shadow_strength }, u_shadow_samples: { value: s.shadow_samples },
    u_shadow_softness: { value: rad(s.shadow_softness_deg) }, u_lod_fade: { value: false },
    u_lod_fade_start: { value: s.lod_fade_start }, u_lod_fade_end: { value: s.lod_fade_end },
  };

  const materials = {};
  function material(name) {
    if (materials[name]) return materials[name];
    const m = new THREE.MeshStandardMaterial({ color: 0xffffff, map: maps.albedo, normalMap: maps.normal,
                                               roughness: 0.6, metalness: 0.0, side: THREE.DoubleSide });
    m.defines = Object.fromEntries(DATA.techniques[name].map((d) => [d, ""]));
    m.onBeforeCompile = (shader) => {
      Object.assign(shader.uniforms, uniforms);
      shader.vertexShader = shader.vertexShader
        .replace("void main() {", DATA.glsl.vertex + "\nvoid main() {")
        .replace("#include <fog_vertex>", "#include <fog_vertex>\n\tparallax_vertex();");
      shader.fragmentShader = shader.fragmentShader
        .replace("void main() {", DATA.glsl.fragment + "\nvoid main() {\n\tvec2 p_uv; vec3 p_color;\n\tparallax_surface(p_uv, p_color);")
        .replace("#include <map_fragment>",
                 "diffuseColor.rgb *= textureGrad(map, p_uv, dFdx(v_uv), dFdy(v_uv)).rgb;")
        .replace("#include <normal_fragment_maps>",
                 "vec3 mapN = decode_normal(textureGrad(normalMap, p_uv, dFdx(v_uv), dFdy(v_uv)).xyz, u_green_sign);\n" +
                 "\tmapN.xy *= normalScale;\n\tnormal = normalize(tbn * mapN);")
        .replace("#include <dithering_fragment>", "#include <dithering_fragment>\n\tif (u_lighting == 0) gl_FragColor = vec4(p_color, 1.0);");
    };
    m.customProgramCacheKey = () => "parallax-" + name;
    return (materials[name] = m);
  }
  const surface = new THREE.Mesh(geometry, material(state.technique));
  scene.add(surface);

  function frame() {
    const aspect = width() / height();
    const c = orbitCamera(bounds, state.polar, state.azimuth, aspect, state.zoom);
    camera.fov = c.fov; camera.aspect = aspect; camera.near = c.near; camera.far = c.far;
    camera.position.set(...c.eye); camera.up.set(...c.up); camera.lookAt(...c.target);
    camera.updateProjectionMatrix();
    const lp = lightPosition(bounds, s);
    uniforms.u_eye.value.set(...c.eye); uniforms.u_light.value.set(...lp); light.position.set(...lp);
    uniforms.u_lighting.value = state.lighting; uniforms.u_shadows.value = state.shadows;
    surface.material = material(state.technique);
    renderer.render(scene, camera);
    document.getElementById("info").textContent = `${state.polar.toFixed(0)} deg, azimuth ${state.azimuth.toFixed(0)}`;
  }

  // --- menu and orbit controls ---
  const ui = document.getElementById("ui");
  ui.hidden = params.has("ui") ? params.get("ui") !== "1" : !!size;
  const menu = document.getElementById("technique");
  for (const name of Object.keys(DATA.techniques)) menu.add(new Option(name, name, false, name === state.technique));
  menu.onchange = () => { state.technique = menu.value; frame(); };
  const lighting = document.getElementById("lighting");
  lighting.value = state.lighting ? "pbr" : "ours";
  lighting.onchange = () => { state.lighting = lighting.value === "pbr" ? 1 : 0; frame(); };
  const shadows = document.getElementById("shadows");
  shadows.checked = state.shadows;
  shadows.onchange = () => { state.shadows = shadows.checked; frame(); };
  let drag = null;
  canvas.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
  canvas.addEventListener("pointerup", () => { drag = null; });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    state.azimuth -= (e.clientX - drag[0]) * 0.4;
    state.polar = Math.max(-89, Math.min(89, state.polar - (e.clientY - drag[1]) * 0.4));
    drag = [e.clientX, e.clientY];
    frame();
  });
  canvas.addEventListener("wheel", (e) => { state.zoom *= Math.exp(-e.deltaY * 0.001); e.preventDefault(); frame(); }, { passive: false });
  window.addEventListener("resize", () => { if (!size) { renderer.setSize(width(), height(), true); frame(); } });

  frame();
  document.title = "ready";
}

main().catch(fail);
