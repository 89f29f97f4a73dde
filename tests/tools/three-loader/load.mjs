// Load one GLB with three.js's GLTFLoader in Node (no browser) and print what a game engine's
// glTF importer sees: meshes, morph targets, the animation's tracks and interpolation.
// usage: node load.mjs FILE.glb   (run from a folder whose node_modules/three holds the
// vendored three.js; tests/test_unity_loader.py sets that up)
import fs from "node:fs";

globalThis.self ??= globalThis; // GLTFLoader reaches URL.createObjectURL through `self` (a browser global)
const THREE = await import("three");
const { GLTFLoader } = await import("three/addons/loaders/GLTFLoader.js");

const bytes = fs.readFileSync(process.argv[2]);
const buffer = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
// Node has no image decoder: textures are reported as not loadable, geometry and animation load
const warnings = [];
console.warn = (...a) => warnings.push(a.join(" "));
console.error = (...a) => warnings.push(a.join(" "));
const gltf = await new GLTFLoader().parseAsync(buffer, "");
const meshes = [];
gltf.scene.traverse((o) => { if (o.isMesh) meshes.push(o); });
const m = meshes[0];
const pos = m.geometry.getAttribute("position");
const morph = m.geometry.morphAttributes.position || [];
const clip = gltf.animations[0];
const track = clip.tracks[0];
const probe = Number(process.argv[3] || 0);
console.log(JSON.stringify({
  revision: THREE.REVISION,
  meshes: meshes.length,
  vertices: pos.count,
  morphTargets: morph.length,
  morphTargetsRelative: m.geometry.morphTargetsRelative,
  influences: m.morphTargetInfluences.length,
  targetNames: Object.keys(m.morphTargetDictionary || {}),
  clips: gltf.animations.length,
  clipName: clip.name,
  duration: clip.duration,
  tracks: clip.tracks.map((t) => t.name),
  discrete: track.getInterpolation() === THREE.InterpolateDiscrete,
  linear: track.getInterpolation() === THREE.InterpolateLinear,
  times: Array.from(track.times),
  sceneExtras: gltf.scene.userData,
  base: [pos.getX(probe), pos.getY(probe), pos.getZ(probe)],
  lastDelta: morph.length ? [morph[morph.length - 1].getX(probe), morph[morph.length - 1].getY(probe), morph[morph.length - 1].getZ(probe)] : null,
  warnings: warnings.length,
}));
