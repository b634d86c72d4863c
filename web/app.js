// drape web client, the entry point: connects the WebSocket stream to the
// view and the panel. Modules (web/js/, no bundler, behind the page's
// import map):
//   wire.js    the binary frames (kind 1 f32, 2 compact, 3 packed), decoded
//   access.js  the control token and the view-only state
//   api.js     the REST client
//   view.js    three.js: cloth, curves, obstacles, camera
//   flow.js    the flow slice of fluid scenes
//   panel.js   parameters, scheme and scene pickers, controls
//   stats.js   the stats table and the real-time badge
//   contact.js the contact row and what limits the speed
//   plot.js    the energy plot
//   state.js   the observable client state (window.drapeClient)
//
// Data flow: GET /api/scene gives the topology (triangles, curves,
// obstacles) and the output rate once per scene; every binary frame then
// overwrites the vertex positions. Text messages {"type":"stats"} feed the
// panel and the energy plot; {"type":"scene"} (or a frame whose scene_gen
// differs) means "fetch the scene again"; {"type":"flow_slice"} feeds the
// flow plane. Unknown message types are ignored (DESIGN.md, WebSocket).

import { captureToken, wsUrl, token } from './js/access.js';
import { api, probeSession } from './js/api.js';
import { forgetFlow, initFlow, onFlowScene, onFlowSlice } from './js/flow.js';
import { initPanel, loadSceneList, showError, showScene } from './js/panel.js';
import { client } from './js/state.js';
import { countFrame, initStats, showStats } from './js/stats.js';
import { buildScene, positionBuffer, positionsUpdated } from './js/view.js';
import { decodeHeader, decodePositions } from './js/wire.js';

window.drapeClient = client;

/** A scene summary (GET or POST /api/scene): rebuilds the view and the panel. */
function onScene(info) {
  buildScene(info);
  client.nVerts = info.n_verts;
  client.sceneGen = info.scene_gen;
  client.sceneName = info.name;
  client.fps = typeof info.fps === 'number' ? info.fps : null;
  showScene(info);
  onFlowScene(info);
}

let sceneLoading = null;

function reloadScene() {
  if (!sceneLoading) {
    sceneLoading = api('GET', '/scene')
      .then(onScene)
      .catch((e) => showError(`loading the scene failed: ${e.message}`))
      .finally(() => {
        sceneLoading = null;
      });
  }
  return sceneLoading;
}

function onFrame(buf) {
  const h = decodeHeader(buf);
  if (!h) return; // not a whole frame of a kind this client knows
  if (h.sceneGen !== client.sceneGen) {
    reloadScene();
    return;
  }
  const out = positionBuffer();
  if (h.nVerts !== client.nVerts || !out) return;
  decodePositions(buf, h, out);
  positionsUpdated();
  client.framesReceived++;
  client.frameKind = h.kind;
  client.lastStep = h.step;
  client.lastSimTime = h.simTime;
  countFrame();
}

function onText(text) {
  let msg;
  try {
    msg = JSON.parse(text);
  } catch {
    return;
  }
  if (msg.type === 'stats') showStats(msg);
  else if (msg.type === 'scene') reloadScene();
  else if (msg.type === 'flow_slice') onFlowSlice(msg);
  // other types: ignored by contract
}

let retryMs = 250;

function setConnection(ok, text) {
  client.connected = ok;
  const el = document.getElementById('connection');
  el.textContent = text;
  el.className = `badge ${ok ? 'good' : 'bad'}`;
}

function connect() {
  const ws = new WebSocket(wsUrl(location.href, token()));
  ws.binaryType = 'arraybuffer';
  ws.onopen = () => {
    retryMs = 250;
    setConnection(true, 'live');
    // After a server restart everything may differ: refetch it all.
    client.sceneGen = null;
    forgetFlow();
    probeSession();
    loadSceneList();
    reloadScene();
  };
  ws.onmessage = (ev) => {
    if (typeof ev.data === 'string') onText(ev.data);
    else onFrame(ev.data);
  };
  ws.onclose = () => {
    setConnection(false, 'reconnecting…');
    setTimeout(connect, retryMs);
    retryMs = Math.min(retryMs * 2, 2000);
  };
}

client.hasToken = captureToken() !== null;
initPanel(onScene);
initFlow();
initStats();
connect();
