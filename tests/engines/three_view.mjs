// three.js's own view of an environment file and of a shbake export, in three.js's own code.
//
//   node three_view.mjs equirect ENV.exr EXPORT.json NORMALS.json
//   node three_view.mjs cube PX.exr NX.exr PY.exr NY.exr PZ.exr NZ.exr EXPORT.json NORMALS.json
//
// prints JSON: {view: 27 SH coefficients of the file as three.js shows it, probe: the export as
// ObjectLoader loads it, e_view / e_probe: getIrradianceAt of both at the normals,
// e_probe_shader: the shader's shGetIrradianceAt of the loaded probe, from its shipped text}.
//
// * equirect: the pixels come from three's EXRLoader (RGBELoader for .hdr); a direction d shows the texel at
//   equirectUv(d), the function of three's own shader chunk (translated from the shipped GLSL
//   text below, which is checked verbatim), sampled as WebGL samples a LinearFilter texture;
//   the SH are that radiance projected with SphericalHarmonics3.getBasisAt, by quadrature.
// * cube: six EXR faces loaded as CubeTextureLoader would hold them, projected by three's own
//   LightProbeGenerator.fromCubeTexture (its canvas read-back is stubbed to hand it the
//   float pixels, scaled by 255 as it divides by 255).
import * as THREE from "three";
import { EXRLoader } from "three/addons/loaders/EXRLoader.js";
import { RGBELoader } from "three/addons/loaders/RGBELoader.js";
import { LightProbeGenerator } from "three/addons/lights/LightProbeGenerator.js";
import fs from "fs";

function readExr(path) {  // EXRLoader, or RGBELoader for Radiance .hdr files
  const buf = fs.readFileSync(path);
  const Loader = path.endsWith(".hdr") ? RGBELoader : EXRLoader;
  return new Loader().setDataType(THREE.FloatType).parse(
    buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength));
}

// three's equirectUv, from its shader chunk text (a change of that text fails here, loudly).
const chunk = THREE.ShaderChunk.common;
const want = [
  "vec2 equirectUv( in vec3 dir ) {",
  "float u = atan( dir.z, dir.x ) * RECIPROCAL_PI2 + 0.5;",
  "float v = asin( clamp( dir.y, - 1.0, 1.0 ) ) * RECIPROCAL_PI + 0.5;",
  "return vec2( u, v );",
];
for (const line of want) {
  if (!chunk.includes(line)) throw new Error(`three.js's equirectUv changed: missing ${line}`);
}
const RECIPROCAL_PI2 = 0.15915494309189535, RECIPROCAL_PI = 0.3183098861837907;
if (!chunk.includes(`#define RECIPROCAL_PI2 ${RECIPROCAL_PI2}`) && !chunk.includes("#define RECIPROCAL_PI2 0.15915494"))
  throw new Error("three.js's RECIPROCAL_PI2 changed");
const atan = Math.atan2, asin = Math.asin, clamp = (v, a, b) => Math.min(Math.max(v, a), b);
const body = want.slice(1, 3).map((l) => l.replace("float ", "const ")).join("\n");
const equirectUv = new Function("dir", "atan", "asin", "clamp", "RECIPROCAL_PI2", "RECIPROCAL_PI",
  `${body}\nreturn [u, v];`);

// three's shader irradiance, shGetIrradianceAt of lights_pars_begin, from its shipped text: each
// "result += shCoefficients[ k ] * EXPR;" term becomes a JS function of (x, y, z).
const lp = THREE.ShaderChunk.lights_pars_begin;
const fn = lp.slice(lp.indexOf("vec3 shGetIrradianceAt( in vec3 normal, in vec3 shCoefficients[ 9 ] ) {"),
  lp.indexOf("vec3 getLightProbeIrradiance("));
const terms = [...fn.matchAll(/shCoefficients\[ (\d) \] \* ([^;]+);/g)].map((m) => [Number(m[1]), m[2]]);
if (terms.length !== 9 || terms.map((t) => t[0]).join() !== "0,1,2,3,4,5,6,7,8")
  throw new Error("three.js's shGetIrradianceAt changed shape");
const shaderTerms = terms.map(([, e]) => new Function("x", "y", "z", `return ${e};`));
function shaderIrradiance(sh, n) {  // uniforms: lightProbe[k] = sh.coefficients[k] * color * intensity
  const [x, y, z] = n, c = sh.coefficients;
  return [0, 1, 2].map((ch) => shaderTerms.reduce((acc, f, k) => acc + c[k].getComponent(ch) * f(x, y, z), 0));
}

function sampleLinear(tex, u, v) {  // WebGL LinearFilter, ClampToEdgeWrapping (DataTexture default)
  const W = tex.width, H = tex.height, ch = tex.data.length / (W * H);
  // WebGL puts row 0 of the data at v = 0, or at v = 1 when the texture says flipY (RGBELoader)
  const x = u * W - 0.5, y = (tex.flipY ? 1 - v : v) * H - 0.5;
  const x0 = Math.floor(x), y0 = Math.floor(y), fx = x - x0, fy = y - y0;
  const at = (xx, yy) => {
    const cx = Math.min(Math.max(xx, 0), W - 1), cy = Math.min(Math.max(yy, 0), H - 1);
    const k = (cy * W + cx) * ch;
    return [tex.data[k], tex.data[k + 1], tex.data[k + 2]];
  };
  const a = at(x0, y0), b = at(x0 + 1, y0), c = at(x0, y0 + 1), d = at(x0 + 1, y0 + 1);
  return [0, 1, 2].map((i) => (1 - fy) * ((1 - fx) * a[i] + fx * b[i]) + fy * ((1 - fx) * c[i] + fx * d[i]));
}

function equirectView(path) {
  const tex = readExr(path);
  const sh = new THREE.SphericalHarmonics3();
  const basis = new Array(9).fill(0);
  const nTheta = 1024, nPhi = 2048;  // midpoint rule in (cos theta, phi): equal solid angles
  const dw = (4 * Math.PI) / (nTheta * nPhi);
  const dir = new THREE.Vector3();
  const acc = new Array(27).fill(0);
  for (let i = 0; i < nTheta; i++) {
    const y = 1 - 2 * (i + 0.5) / nTheta, r = Math.sqrt(Math.max(0, 1 - y * y));
    for (let j = 0; j < nPhi; j++) {
      const p = 2 * Math.PI * (j + 0.5) / nPhi;
      dir.set(r * Math.cos(p), y, r * Math.sin(p));
      const [u, v] = equirectUv(dir, atan, asin, clamp, RECIPROCAL_PI2, RECIPROCAL_PI);
      const L = sampleLinear(tex, u, v);
      THREE.SphericalHarmonics3.getBasisAt(dir, basis);
      for (let k = 0; k < 9; k++) for (let c = 0; c < 3; c++) acc[3 * k + c] += L[c] * basis[k] * dw;
    }
  }
  return sh.fromArray(acc);
}

function cubeView(paths) {
  const faces = paths.map(readExr);
  const images = faces.map((t) => {
    // the canvas read-back of LightProbeGenerator gets the face as an image, row 0 at the top
    const W = t.width, H = t.height, ch = t.data.length / (W * H);
    const data = new Float32Array(W * H * 4);
    for (let y = 0; y < H; y++) for (let x = 0; x < W; x++) for (let c = 0; c < 4; c++)
      data[(y * W + x) * 4 + c] = c < 3 ? 255 * t.data[((H - 1 - y) * W + x) * ch + c] : 255;
    return { width: W, height: H, data };
  });
  globalThis.document = {
    createElement: () => {
      let img = null;
      return { width: 0, height: 0,
        getContext: () => ({ drawImage: (i) => { img = i; },
          getImageData: () => ({ data: img.data, width: img.width, height: img.height }) }) };
    },
  };
  const cube = new THREE.CubeTexture(images);
  cube.colorSpace = THREE.LinearSRGBColorSpace;
  return LightProbeGenerator.fromCubeTexture(cube).sh;
}

const mode = process.argv[2];
const args = process.argv.slice(3);
const view = mode === "equirect" ? equirectView(args[0]) : cubeView(args.slice(0, 6));
const [exportPath, normalsPath] = mode === "equirect" ? args.slice(1) : args.slice(6);
const probe = new THREE.ObjectLoader().parse(JSON.parse(fs.readFileSync(exportPath, "utf8")));
if (!probe.isLightProbe) throw new Error("ObjectLoader did not return a LightProbe");
const normals = JSON.parse(fs.readFileSync(normalsPath, "utf8"));
const irr = (sh) => normals.map((n) => sh.getIrradianceAt(new THREE.Vector3(...n), new THREE.Vector3()).toArray());
console.log(JSON.stringify({ view: view.toArray(), probe: probe.sh.toArray(), intensity: probe.intensity,
  e_view: irr(view), e_probe: irr(probe.sh), three: THREE.REVISION,
  e_probe_shader: normals.map((n) => shaderIrradiance(probe.sh, n).map((v) => v * probe.intensity)) }));
