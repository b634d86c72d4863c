// The flow slice of scenes with a fluid: `{"type":"flow_slice"}` messages
// (README "Live server"), drawn as a semi-transparent textured plane at the
// fluid box's mid-y, coloured by speed, with a legend and a checkbox.

import * as THREE from 'three';
import { $, client, finite } from './state.js';
import { scene3 } from './view.js';

// Speed colour ramp, 0 → 1 of speed_max: deep blue, cyan, green, yellow, red.
const RAMP_STOPS = [
  [0.0, [0x22, 0x2b, 0x8f]],
  [0.25, [0x1f, 0x9b, 0xd4]],
  [0.5, [0x42, 0xbe, 0x6b]],
  [0.75, [0xf1, 0xd0, 0x42]],
  [1.0, [0xe0, 0x3b, 0x2c]],
];
/** 256 RGB triples: RAMP[3q..3q+3] is the colour of the quantised speed q. */
const RAMP = (() => {
  const out = new Uint8Array(3 * 256);
  for (let q = 0; q < 256; q++) {
    const t = q / 255;
    let i = 0;
    while (i < RAMP_STOPS.length - 2 && t > RAMP_STOPS[i + 1][0]) i++;
    const [t0, c0] = RAMP_STOPS[i];
    const [t1, c1] = RAMP_STOPS[i + 1];
    const f = Math.min(Math.max((t - t0) / (t1 - t0), 0), 1);
    for (let c = 0; c < 3; c++) out[3 * q + c] = Math.round(c0[c] + f * (c1[c] - c0[c]));
  }
  return out;
})();

function drawRampLegend() {
  const c = $('flow-ramp');
  const g = c.getContext('2d');
  const img = g.createImageData(c.width, c.height);
  for (let x = 0; x < c.width; x++) {
    const q = Math.round((x / Math.max(c.width - 1, 1)) * 255);
    for (let y = 0; y < c.height; y++) {
      const i = 4 * (y * c.width + x);
      img.data.set([RAMP[3 * q], RAMP[3 * q + 1], RAMP[3 * q + 2], 255], i);
    }
  }
  g.putImageData(img, 0, 0);
}

const flowMaterial = new THREE.MeshBasicMaterial({
  transparent: true,
  opacity: 0.6,
  side: THREE.DoubleSide,
  depthWrite: false,
});
let flowMesh = null;
let flowTexture = null;
let flowKey = null; // the geometry the plane was built for
let latestFlow = null; // the newest valid message (any scene)

function disposeFlow() {
  if (flowMesh) {
    scene3.remove(flowMesh);
    flowMesh.geometry.dispose();
    flowTexture.dispose();
    flowMaterial.map = null;
  }
  flowMesh = null;
  flowTexture = null;
  flowKey = null;
  client.flow = null;
  updateFlowVisibility();
}

function validFlowSlice(m) {
  return (
    m.plane === 'y' &&
    Number.isInteger(m.nx) &&
    Number.isInteger(m.nz) &&
    m.nx > 0 &&
    m.nz > 0 &&
    finite(m.cell_size) &&
    m.cell_size > 0 &&
    Array.isArray(m.origin) &&
    m.origin.length === 3 &&
    m.origin.every(finite) &&
    finite(m.speed_max) &&
    Array.isArray(m.speed) &&
    m.speed.length === m.nx * m.nz
  );
}

/** A `{"type":"flow_slice"}` message. */
export function onFlowSlice(msg) {
  if (!validFlowSlice(msg)) return;
  client.flowMessages++;
  latestFlow = msg;
  // A slice of another scene waits for onFlowScene (or is dropped by it).
  if (client.hasFluid && msg.scene_gen === client.sceneGen) showFlowSlice(msg);
}

/** A new scene summary: drops the old plane, shows this scene's slice if it came first. */
export function onFlowScene(info) {
  disposeFlow();
  client.hasFluid = !!info.fluid;
  $('flow-toggle').hidden = !client.hasFluid;
  if (client.hasFluid && latestFlow && latestFlow.scene_gen === info.scene_gen) showFlowSlice(latestFlow);
  else updateFlowVisibility();
}

/** Forgets every slice (a new connection: the server may have restarted). */
export function forgetFlow() {
  latestFlow = null;
}

/** Draws (building the plane if its grid changed) one flow_slice message. */
function showFlowSlice(msg) {
  const { nx, nz, cell_size: h, origin } = msg;
  const key = `${nx}x${nz}/${h}@${origin.join(',')}`;
  if (key !== flowKey) {
    disposeFlow();
    flowTexture = new THREE.DataTexture(new Uint8Array(4 * nx * nz), nx, nz, THREE.RGBAFormat);
    flowTexture.colorSpace = THREE.SRGBColorSpace;
    flowTexture.magFilter = THREE.LinearFilter;
    flowTexture.minFilter = THREE.LinearFilter;
    flowTexture.generateMipmaps = false;
    flowMaterial.map = flowTexture;
    flowMaterial.needsUpdate = true;
    // The plane covers the sampled cells: centres origin + (i, k)·h. Built
    // in x–y, then turned into x–z (texture v along +z, row 0 at the bottom).
    const g = new THREE.PlaneGeometry(nx * h, nz * h);
    g.rotateX(Math.PI / 2);
    flowMesh = new THREE.Mesh(g, flowMaterial);
    flowMesh.name = 'flow-slice';
    flowMesh.renderOrder = 1;
    flowMesh.position.set(origin[0] + 0.5 * (nx - 1) * h, origin[1], origin[2] + 0.5 * (nz - 1) * h);
    scene3.add(flowMesh);
    flowKey = key;
  }
  const data = flowTexture.image.data;
  for (let i = 0; i < nx * nz; i++) {
    const q = Math.min(Math.max(msg.speed[i] | 0, 0), 255);
    data[4 * i] = RAMP[3 * q];
    data[4 * i + 1] = RAMP[3 * q + 1];
    data[4 * i + 2] = RAMP[3 * q + 2];
    data[4 * i + 3] = 255;
  }
  flowTexture.needsUpdate = true;
  client.flow = { sceneGen: msg.scene_gen, step: msg.step, simTime: msg.sim_time, nx, nz, speedMax: msg.speed_max };
  $('flow-max').textContent = `${Number(msg.speed_max.toPrecision(3))} m/s`;
  updateFlowVisibility();
}

function updateFlowVisibility() {
  const on = $('chk-flow').checked && flowMesh !== null;
  if (flowMesh) flowMesh.visible = on;
  $('flow-legend').hidden = !on;
  client.flowVisible = on;
}

/** Draws the legend's ramp and wires the checkbox. */
export function initFlow() {
  $('chk-flow').addEventListener('change', updateFlowVisibility);
  drawRampLegend();
}
