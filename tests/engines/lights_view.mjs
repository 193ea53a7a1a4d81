// The directional lights of a shbake export as the engine's own code loads them.
//
//   node lights_view.mjs three EXPORT.json    three.js's ObjectLoader
//   node lights_view.mjs babylon EXPORT.json  Babylon's DirectionalLight, built as the file says
//
// prints JSON {lights: [{towards: unit vector to the light in the engine's world, irradiance:
// the colour times intensity the shader receives (RGB), ...}], lambert: the diffuse factor the
// engine's shader applies to a direct light, from its shipped text (checked verbatim: a change
// of that text fails here, loudly)}.
import fs from "fs";

const [mode, path] = process.argv.slice(2);
const doc = JSON.parse(fs.readFileSync(path, "utf8"));

function need(text, line, what) {
  if (!text.includes(line)) throw new Error(`${what} changed: missing ${line}`);
}

if (mode === "three") {
  const THREE = await import("three");
  const root = new THREE.ObjectLoader().parse(doc);
  root.updateMatrixWorld(true);
  const lights = [];
  root.traverse((o) => {
    if (!o.isDirectionalLight) return;
    // WebGLLights: direction = light position - target position (world), color * intensity
    const p = new THREE.Vector3().setFromMatrixPosition(o.matrixWorld);
    const t = new THREE.Vector3().setFromMatrixPosition(o.target.matrixWorld);
    const e = o.color.clone().multiplyScalar(o.intensity);
    lights.push({ towards: p.sub(t).normalize().toArray(), irradiance: [e.r, e.g, e.b],
                  target_is_probe: o.target === root, parent_is_probe: o.parent === root });
  });
  const src = fs.readFileSync("node_modules/three/src/renderers/webgl/WebGLLights.js", "utf8");
  need(src, "uniforms.color.copy( color ).multiplyScalar( intensity );", "three.js's WebGLLights");
  need(src, "vector3.setFromMatrixPosition( light.target.matrixWorld );", "three.js's WebGLLights");
  need(src, "uniforms.direction.sub( vector3 );", "three.js's WebGLLights");
  const C = THREE.ShaderChunk;
  need(C.common, "vec3 BRDF_Lambert( const in vec3 diffuseColor ) {\n\treturn RECIPROCAL_PI * diffuseColor;", "three.js's BRDF_Lambert");
  need(C.lights_physical_pars_fragment, "irradiance = dotNL * directLight.color;", "three.js's RE_Direct_Physical");
  // the direct light and the probe's irradiance meet the same Lambert term (1/pi)
  need(C.lights_physical_pars_fragment, "vec3 diffuseBRDF = BRDF_Lambert( material.diffuseContribution );", "three.js's RE_Direct_Physical");
  need(C.lights_physical_pars_fragment, "reflectedLight.directDiffuse += irradiance * diffuseBRDF * ( 1.0 - F );", "three.js's RE_Direct_Physical");
  need(C.lights_physical_pars_fragment, "vec3 diffuse = irradiance * BRDF_Lambert( material.diffuseContribution ) * ( 1.0 - singleScattering - multiScattering );", "three.js's RE_IndirectDiffuse_Physical");
  need(C.lights_fragment_begin, "irradiance += getLightProbeIrradiance( lightProbe, geometryNormal );", "three.js's probe irradiance");
  console.log(JSON.stringify({ lights, lambert: 1 / Math.PI, color_management: THREE.ColorManagement.enabled }));
} else if (mode === "babylon") {
  const BABYLON = await import("@babylonjs/core");
  const scene = new BABYLON.Scene(new BABYLON.NullEngine());
  const lights = (doc.directionalLights || []).map((d) => {
    const l = new BABYLON.DirectionalLight(d.name, BABYLON.Vector3.FromArray(d.direction), scene);
    l.diffuse = BABYLON.Color3.FromArray(d.diffuse);
    l.intensity = d.intensity;
    // the light's uniforms: its direction, and diffuse * intensity * photometric scale
    const s = l._getPhotometricScale();
    return { towards: l.direction.normalizeToNew().scale(-1).asArray(),
             irradiance: l.diffuse.scale(l.intensity * s).asArray(), photometric_scale: s };
  });
  await import("@babylonjs/core/Shaders/ShadersInclude/pbrDirectLightingFunctions.js");
  const fn = BABYLON.ShaderStore.IncludesShadersStore.pbrDirectLightingFunctions;
  need(fn, "vec3 computeDiffuseLighting(preLightingInfo info,vec3 lightColor) {vec3 diffuseTerm=vec3(1.0/PI);", "Babylon's PBR diffuse");
  need(fn, "return diffuseTerm*info.attenuation*info.NdotL*lightColor;}", "Babylon's PBR diffuse");
  console.log(JSON.stringify({ lights, lambert: 1 / Math.PI }));
} else {
  throw new Error(`mode must be three or babylon, got ${mode}`);
}
