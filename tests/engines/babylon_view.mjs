// Babylon's own view of an environment file and of a shbake export, in Babylon's own code.
//
//   node babylon_view.mjs equirect ENV.exr EXPORT.json NORMALS.json [FACE_SIZE [faces]]
//   node babylon_view.mjs cube PX.exr NX.exr PY.exr NY.exr PZ.exr NZ.exr EXPORT.json NORMALS.json
//
// prints JSON {view, ours: the two SphericalPolynomials (x, y, z, xx, yy, zz, xy, yz, zx);
// e_view_poly, e_ours_poly: the default PBR path's computeEnvironmentIrradiance (the polynomial)
// at the normals; e_view_sh, e_ours_sh: the SPHERICAL_HARMONICS path (preScaledHarmonics)}.
//
// * equirect: EXRCubeTexture's (HDRCubeTexture's for .hdr) own data path, run on the CPU: its reader
//   (ReadExrDataAsync), PanoramaToCubeMapTools.ConvertPanoramaToCubemap, then
//   CubeMapToSphericalPolynomialTools.ConvertCubeMapToSphericalPolynomial, as
//   EnvCubeTexture._loadTexture calls them; only the GPU upload is left out (NullEngine has no GL).
// * cube: six faces read by Babylon's EXR reader and given to the same SH tool as CubeTexture's
//   faces (right = +X = px, left = nx, up = py, down = ny, front = pz, back = nz).
// The shader formulas evaluated here are Babylon's, checked verbatim against the shipped shader
// text (harmonicsFunctions.fx), not written from its documentation.
import * as BABYLON from "@babylonjs/core";
import { ReadExrDataAsync } from "@babylonjs/core/Materials/Textures/Loaders/exrTextureLoader.js";
import "@babylonjs/core/Shaders/ShadersInclude/harmonicsFunctions.js";
import fs from "fs";

const buffer = (path) => { const b = fs.readFileSync(path); return b.buffer.slice(b.byteOffset, b.byteOffset + b.byteLength); };
const KEYS = ["x", "y", "z", "xx", "yy", "zz", "xy", "yz", "zx"];
const asJson = (sp) => Object.fromEntries(KEYS.map((k) => [k, sp[k].asArray()]));

// the two irradiance functions of Babylon's shader, as the shipped text writes them
const fx = BABYLON.ShaderStore.IncludesShadersStore.harmonicsFunctions;
for (const piece of ["vec3 computeEnvironmentIrradiance(vec3 normal) {return vSphericalL00",
  "+ vSphericalL1_1*(normal.y)\n+ vSphericalL10*(normal.z)\n+ vSphericalL11*(normal.x)",
  "+ vSphericalL2_2*(normal.y*normal.x)\n+ vSphericalL2_1*(normal.y*normal.z)",
  "+ vSphericalL20*((3.0*normal.z*normal.z)-1.0)\n+ vSphericalL21*(normal.z*normal.x)",
  "+ vSphericalL22*(normal.x*normal.x-(normal.y*normal.y));}",
  "vec3 C1=vSphericalZZ.rgb;vec3 Cx=vSphericalX.rgb;vec3 Cy=vSphericalY.rgb;vec3 Cz=vSphericalZ.rgb;vec3 Cxx_zz=vSphericalXX_ZZ.rgb;",
  "vec3 a1=Cyy_zz*Ny+Cy;vec3 a2=Cyz*Nz+a1;vec3 b1=Czx*Nz+Cx;vec3 b2=Cxy*Ny+b1;vec3 b3=Cxx_zz*Nx+b2;vec3 t1=Cz *Nz+C1;vec3 t2=a2 *Ny+t1;vec3 t3=b3 *Nx+t2;return t3;}"]) {
  if (!fx.includes(piece)) throw new Error(`Babylon's harmonicsFunctions changed: missing ${piece}`);
}
function polyPath(sp, n) {  // computeEnvironmentIrradiance without SPHERICAL_HARMONICS
  const [Nx, Ny, Nz] = n;  // uniforms as PBRBaseMaterial uploads them: XX_ZZ = xx - zz etc.
  return [0, 1, 2].map((c) => {
    const g = (k) => sp[k].asArray()[c];
    const C1 = g("zz"), Cx = g("x"), Cy = g("y"), Cz = g("z"), Cxx_zz = g("xx") - g("zz"),
      Cyy_zz = g("yy") - g("zz"), Cxy = g("xy"), Cyz = g("yz"), Czx = g("zx");
    const a1 = Cyy_zz * Ny + Cy, a2 = Cyz * Nz + a1, b1 = Czx * Nz + Cx, b2 = Cxy * Ny + b1,
      b3 = Cxx_zz * Nx + b2, t1 = Cz * Nz + C1, t2 = a2 * Ny + t1;
    return Nx * b3 + t2;
  });
}
function shPath(sp, n) {  // computeEnvironmentIrradiance with SPHERICAL_HARMONICS
  const h = sp.preScaledHarmonics, [x, y, z] = n;
  return [0, 1, 2].map((c) => {
    const g = (k) => h[k].asArray()[c];
    return g("l00") + g("l1_1") * y + g("l10") * z + g("l11") * x + g("l2_2") * (y * x)
      + g("l2_1") * (y * z) + g("l20") * (3 * z * z - 1) + g("l21") * (z * x) + g("l22") * (x * x - y * y);
  });
}

const mode = process.argv[2];
const args = process.argv.slice(3);
let view, exportPath, normalsPath;
if (mode === "equirect") {
  const size = Number(args[3] || 128);
  const Texture = args[0].endsWith(".hdr") ? BABYLON.HDRCubeTexture : BABYLON.EXRCubeTexture;
  const data = await Texture.prototype._getCubeMapTextureDataAsync.call({}, buffer(args[0]), size, false);
  view = BABYLON.CubeMapToSphericalPolynomialTools.ConvertCubeMapToSphericalPolynomial(data);
  [exportPath, normalsPath] = args.slice(1, 3);
  if (args[4] === "faces")  // Babylon's cube of the file, faces +X..-Z as it uploads them
    globalThis.facesOut = ["right", "left", "up", "down", "front", "back"].map((f) => Array.from(data[f]));
} else {
  const faces = [];
  for (const p of args.slice(0, 6)) {
    // Babylon's EXR reader returns rows bottom first (as a 2D texture is uploaded); a cube face
    // is an image, top row first, as CubeTexture uploads it and reads it back for its SH
    const exr = await ReadExrDataAsync(buffer(p));
    const n = exr.width, ch = exr.data.length / (n * n);
    const rgb = new Float32Array(n * n * 3);
    for (let y = 0; y < n; y++) for (let x = 0; x < n; x++) for (let c = 0; c < 3; c++)
      rgb[3 * (y * n + x) + c] = exr.data[ch * ((n - 1 - y) * n + x) + c];
    faces.push(rgb);
  }
  const n = Math.round(Math.sqrt(faces[0].length / 3));
  view = BABYLON.CubeMapToSphericalPolynomialTools.ConvertCubeMapToSphericalPolynomial({
    size: n, right: faces[0], left: faces[1], up: faces[2], down: faces[3], front: faces[4],
    back: faces[5], format: 4, type: 1, gammaSpace: false });
  [exportPath, normalsPath] = args.slice(6, 8);
}
const file = JSON.parse(fs.readFileSync(exportPath, "utf8"));
const ours = BABYLON.SphericalPolynomial.FromArray(file.fromArray);
const normals = JSON.parse(fs.readFileSync(normalsPath, "utf8"));
console.log(JSON.stringify({
  view: asJson(view), ours: asJson(ours), babylon: BABYLON.Engine.Version,
  e_view_poly: normals.map((n) => polyPath(view, n)), e_ours_poly: normals.map((n) => polyPath(ours, n)),
  e_view_sh: normals.map((n) => shPath(view, n)), e_ours_sh: normals.map((n) => shPath(ours, n)),
  faces: globalThis.facesOut,
}));
