// Babylon's glTF loader (@babylonjs/loaders, EXT_lights_image_based: the extension's reference
// implementation) on a .gltf file, in a NullEngine.  The loader's last step,
// RawCubeTexture.updateRGBDAsync, decodes RGBD on the GPU, which a NullEngine has not; it is
// replaced by a stand-in that keeps what the loader hands it (and engine.createRawCubeTexture by
// one that allocates no GL texture): the spherical polynomial it built
// from irradianceCoefficients, the lod scale, the size, and each mip's face images (PNG bytes).
// KHR_lights_punctual's directional lights come back as the loader made them: the direction
// each points away from (world axes, through the loader's root node), diffuse * intensity *
// photometric scale, and the falloff type.
//   node babylon_gltf.mjs FILE.gltf  ->  JSON {polynomial, lodGenerationScale, size, lights, mips: [[base64 PNG x 6], ...]}
import * as BABYLON from "@babylonjs/core";
import "@babylonjs/loaders/glTF/index.js";
import fs from "fs";

let captured = null;
BABYLON.RawCubeTexture.prototype.updateRGBDAsync = async function (data, sp, lodScale) {
  captured = { data, sp, lodScale, size: this.getSize().width };
  return this;
};
const engine = new BABYLON.NullEngine();
engine.createRawCubeTexture = function (data, size) {  // NullEngine has no GL to allocate one
  const t = new BABYLON.InternalTexture(this, BABYLON.InternalTextureSource.CubeRaw);
  t.isCube = true;
  t.baseWidth = t.baseHeight = t.width = t.height = size;
  t.isReady = true;
  return t;
};
const scene = new BABYLON.Scene(engine);
const text = fs.readFileSync(process.argv[2]);
const url = "data:model/gltf+json;base64," + text.toString("base64");
await BABYLON.SceneLoader.AppendAsync("", url, scene, null, ".gltf");
if (!captured) throw new Error("the loader never reached the environment texture");
const KEYS = ["x", "y", "z", "xx", "yy", "zz", "xy", "yz", "zx"];
const lights = scene.lights.filter((l) => l instanceof BABYLON.DirectionalLight).map((l) => {
  const world = l.parent ? l.parent.computeWorldMatrix(true) : BABYLON.Matrix.Identity();
  const d = BABYLON.Vector3.TransformNormal(l.direction, world).normalize();
  return { name: l.name, towards: d.scale(-1).asArray(), falloff: l.falloffType,
           gltf_falloff: BABYLON.Light.FALLOFF_GLTF,
           irradiance: l.diffuse.scale(l.intensity * l._getPhotometricScale()).asArray() };
});
console.log(JSON.stringify({
  polynomial: Object.fromEntries(KEYS.map((k) => [k, captured.sp[k].asArray()])),
  lodGenerationScale: captured.lodScale, size: captured.size,
  environment: scene.environmentTexture ? scene.environmentTexture.name : null, lights,
  mips: captured.data.map((faces) => faces.map((f) => Buffer.from(f.buffer, f.byteOffset, f.byteLength).toString("base64"))),
}));
