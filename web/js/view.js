// The three.js view: renderer, orbit camera, lights, and the per-scene
// objects (cloth mesh, curves, obstacles) built from a `GET /api/scene`
// summary. Frames only overwrite the cloth's position buffer; normals and
// the height colouring are recomputed here, per frame.

import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { $, client } from './state.js';

const canvas = $('scene-canvas');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true });
renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
export const scene3 = new THREE.Scene();
scene3.background = new THREE.Color(0x1b1e24);
window.drapeScene = scene3; // for the browser tests
const camera = new THREE.PerspectiveCamera(45, 1, 0.01, 1000);
camera.up.set(0, 0, 1); // the simulation is z-up
camera.position.set(0, -3, 2.2);
const controls = new OrbitControls(camera, canvas);
controls.enableDamping = true;

scene3.add(new THREE.HemisphereLight(0xdde6ff, 0x303038, 1.2));
const sun = new THREE.DirectionalLight(0xffffff, 2.0);
sun.position.set(2, -3, 5);
scene3.add(sun);
const rim = new THREE.DirectionalLight(0x99bbff, 0.8);
rim.position.set(-3, 2, -2);
scene3.add(rim);

const clothMaterial = new THREE.MeshStandardMaterial({
  vertexColors: true,
  side: THREE.DoubleSide,
  roughness: 0.75,
  metalness: 0.0,
});
const lineMaterial = new THREE.LineBasicMaterial({ color: 0xffd479 });
const obstacleMaterial = new THREE.MeshStandardMaterial({
  color: 0x8a96a8,
  transparent: true,
  opacity: 0.55,
  side: THREE.DoubleSide,
  roughness: 0.9,
});

// Per-scene objects, rebuilt by buildScene().
let group = null;
let positionAttr = null;
let colorAttr = null;
let clothGeometry = null;

function resize() {
  const w = canvas.clientWidth;
  const h = canvas.clientHeight;
  const ratio = renderer.getPixelRatio();
  if (canvas.width !== Math.floor(w * ratio) || canvas.height !== Math.floor(h * ratio)) {
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
  }
}

function render() {
  resize();
  controls.update();
  renderer.render(scene3, camera);
  requestAnimationFrame(render);
}
requestAnimationFrame(render);

function disposeGroup() {
  if (!group) return;
  group.traverse((o) => o.geometry && o.geometry.dispose());
  scene3.remove(group);
  group = null;
}

/** Builds the meshes of a scene summary (GET /api/scene); hidden until its first frame. */
export function buildScene(info) {
  disposeGroup();
  group = new THREE.Group();
  const n = info.n_verts;
  positionAttr = new THREE.BufferAttribute(new Float32Array(3 * n), 3);
  positionAttr.setUsage(THREE.DynamicDrawUsage);
  colorAttr = new THREE.BufferAttribute(new Float32Array(3 * n), 3);
  colorAttr.setUsage(THREE.DynamicDrawUsage);

  clothGeometry = new THREE.BufferGeometry();
  clothGeometry.setAttribute('position', positionAttr);
  clothGeometry.setAttribute('color', colorAttr);
  clothGeometry.setIndex(new THREE.BufferAttribute(Uint32Array.from(info.triangles.flat()), 1));
  const cloth = new THREE.Mesh(clothGeometry, clothMaterial);
  cloth.frustumCulled = false; // positions change every frame
  cloth.name = 'cloth';
  group.add(cloth);

  // Curves (suspension lines, chords) share the cloth's position buffer.
  const seg = [];
  for (const line of info.lines) {
    for (let i = 0; i + 1 < line.length; i++) seg.push(line[i], line[i + 1]);
  }
  if (seg.length) {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', positionAttr);
    g.setIndex(new THREE.BufferAttribute(Uint32Array.from(seg), 1));
    const lines = new THREE.LineSegments(g, lineMaterial);
    lines.frustumCulled = false;
    group.add(lines);
  }

  for (const o of info.obstacles) {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(Float32Array.from(o.positions.flat()), 3));
    g.setIndex(new THREE.BufferAttribute(Uint32Array.from(o.triangles.flat()), 1));
    g.computeVertexNormals();
    const m = new THREE.Mesh(g, obstacleMaterial);
    m.name = `obstacle:${o.kind}`;
    group.add(m);
  }
  group.visible = false; // until the first frame of this scene arrives
  scene3.add(group);
  frameCamera(info.bounds);
}

function frameCamera(bounds) {
  const lo = new THREE.Vector3(...bounds.min);
  const hi = new THREE.Vector3(...bounds.max);
  const center = lo.clone().add(hi).multiplyScalar(0.5);
  const radius = Math.max(hi.clone().sub(lo).length() / 2, 1e-3);
  controls.target.copy(center);
  camera.position.copy(center).add(new THREE.Vector3(0.15, -1.9, 1.3).multiplyScalar(radius * 1.35));
  camera.near = radius / 100;
  camera.far = radius * 100;
  camera.updateProjectionMatrix();
  controls.update();
}

/**
 * The cloth's position buffer (3·n_verts floats) for a frame to be decoded
 * into, or null before the first scene is built.
 */
export const positionBuffer = () => (positionAttr ? positionAttr.array : null);

/** Shows the positions just written into positionBuffer(). */
export function positionsUpdated() {
  positionAttr.needsUpdate = true;
  clothGeometry.computeVertexNormals();
  colorByHeight(positionAttr.array);
  group.visible = true;
}

const LOW = new THREE.Color(0x3f6fb5);
const HIGH = new THREE.Color(0xf2c879);
const tmpColor = new THREE.Color();

/** Colours the cloth by height (z) so small vibrations are visible. */
function colorByHeight(pos) {
  let zmin = Infinity;
  let zmax = -Infinity;
  for (let i = 2; i < pos.length; i += 3) {
    if (pos[i] < zmin) zmin = pos[i];
    if (pos[i] > zmax) zmax = pos[i];
  }
  const span = zmax - zmin;
  const col = colorAttr.array;
  for (let v = 0; v < pos.length / 3; v++) {
    const t = span > 1e-9 ? (pos[3 * v + 2] - zmin) / span : 0.5;
    tmpColor.copy(LOW).lerp(HIGH, t);
    col[3 * v] = tmpColor.r;
    col[3 * v + 1] = tmpColor.g;
    col[3 * v + 2] = tmpColor.b;
  }
  colorAttr.needsUpdate = true;
}

export function setWireframe(on) {
  client.wireframe = on;
  clothMaterial.wireframe = on;
  obstacleMaterial.wireframe = on;
  $('btn-wire').classList.toggle('active', on);
}
