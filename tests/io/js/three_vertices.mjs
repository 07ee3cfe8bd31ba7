// What three.js plays: load a GLB with GLTFLoader, set an AnimationMixer to each time, and print the
// world positions of every mesh vertex (SkinnedMesh.getVertexPosition, times matrixWorld) as JSON.
// usage: node three_vertices.mjs NODE_MODULES MODEL.glb ANIMATION T0 T1 ...
import fs from "node:fs";
import path from "node:path";
import { pathToFileURL } from "node:url";

const [modules, model, animName, ...ts] = process.argv.slice(2);
if (ts.some((t) => Number.isNaN(Number(t)))) { console.error(`times must be numbers, got ${ts}`); process.exit(2); }
const THREE = await import(pathToFileURL(path.join(modules, "three/build/three.module.js")));
const { GLTFLoader } = await import(pathToFileURL(path.join(modules, "three/examples/jsm/loaders/GLTFLoader.js")));
const buf = fs.readFileSync(model);
const ab = buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength);
const gltf = await new Promise((ok, fail) => new GLTFLoader().parse(ab, "", ok, fail));
const clip = gltf.animations.find((a) => a.name === animName);
if (!clip) { console.error(`no animation ${animName}`); process.exit(2); }
const scene = gltf.scene;
const mixer = new THREE.AnimationMixer(scene);
const action = mixer.clipAction(clip);
action.setLoop(THREE.LoopOnce);  // the default LoopRepeat wraps the last key's time back to the first
action.clampWhenFinished = true;
action.play();
// meshes in glTF node-index order, primitives in order (GLTFLoader's association map)
const meshes = [];
scene.traverse((o) => {
  if (o.isMesh) {
    const a = gltf.parser.associations.get(o);
    meshes.push({ o, node: a ? a.nodes ?? -1 : -1, prim: a && a.primitives !== undefined ? a.primitives : 0 });
  }
});
const nodeOf = (m) => {  // a primitive of a multi-primitive mesh is a child of the node's Group
  if (m.node !== undefined && m.node >= 0) return m.node;
  const a = gltf.parser.associations.get(m.o.parent);
  return a && a.nodes !== undefined ? a.nodes : -1;
};
meshes.sort((a, b) => nodeOf(a) - nodeOf(b) || a.prim - b.prim);
const out = [];
const v = new THREE.Vector3();
for (const t of ts.map(Number)) {
  mixer.setTime(t);
  scene.updateMatrixWorld(true);
  const frame = [];
  for (const { o } of meshes) {
    const n = o.geometry.attributes.position.count;
    for (let i = 0; i < n; i++) {
      o.getVertexPosition(i, v);  // morph targets, then skinning for a SkinnedMesh (mesh-local)
      v.applyMatrix4(o.matrixWorld);
      frame.push(v.x, v.y, v.z);
    }
  }
  out.push(frame);
}
process.stdout.write(JSON.stringify({ nodes: meshes.map(nodeOf), frames: out }));
