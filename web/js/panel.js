// The control panel: parameter rows (log slider + number field for k, m, κ,
// Δt), scheme and scene pickers, play/pause/step/reset, wireframe, the error
// box, and the read-only state (controls disabled, "view only" badge) when
// the server refuses this client control (access.js).

import { onAccessChange } from './access.js';
import { api } from './api.js';
import { clearPlot } from './plot.js';
import { $, client, finite, stepsPerFrame } from './state.js';
import { showStats } from './stats.js';
import { policyLabel, presetPatch } from './step.js';
import { setWireframe } from './view.js';

// Log sliders: position 0..1000 maps to [min, max] logarithmically.
// κ's slider reserves position 0 for κ = 0 (no damping).
const PARAMS = [
  { key: 'k', label: 'k  spring constant (N/m)', min: 1, max: 1e6 },
  { key: 'm', label: 'm  point mass (kg)', min: 1e-3, max: 1e3 },
  { key: 'kappa', label: 'κ  damping (1/s)', min: 1e-4, max: 1e3, zero: true },
  { key: 'dt', label: 'Δt  time step (s)', min: 1e-6, max: 1e-1 },
];
const SLIDER_MAX = 1000;

function toSlider(p, v) {
  if (p.zero && v <= 0) return 0;
  const f = (Math.log10(Math.max(v, p.min)) - Math.log10(p.min)) / (Math.log10(p.max) - Math.log10(p.min));
  return Math.round(Math.min(Math.max(f, 0), 1) * SLIDER_MAX);
}

function fromSlider(p, s) {
  if (p.zero && s <= 0) return 0;
  const f = s / SLIDER_MAX;
  return Number((10 ** (Math.log10(p.min) + f * (Math.log10(p.max) - Math.log10(p.min)))).toPrecision(4));
}

export function showError(message, field) {
  const el = $('error');
  el.textContent = message;
  el.hidden = false;
  for (const e of document.querySelectorAll('.field-error')) e.textContent = '';
  if (field) {
    const fe = document.querySelector(`.field-error[data-field="${field}"]`);
    if (fe) fe.textContent = message;
  }
}

function clearError() {
  $('error').hidden = true;
  $('error').textContent = '';
  for (const e of document.querySelectorAll('.field-error')) e.textContent = '';
}

function buildParamRows() {
  const box = $('params');
  const schemeRow = $('scheme-select').closest('.row');
  for (const p of PARAMS) {
    const row = document.createElement('div');
    row.className = 'row';
    row.innerHTML = `
      <label for="num-${p.key}">${p.label}</label>
      <div class="controls">
        <input type="range" id="slider-${p.key}" min="0" max="${SLIDER_MAX}" step="1" data-control>
        <input type="number" id="num-${p.key}" step="any" data-control>
      </div>
      <div class="field-error" data-field="${p.key}"></div>`;
    box.insertBefore(row, schemeRow);
    const slider = row.querySelector('input[type=range]');
    const num = row.querySelector('input[type=number]');
    slider.addEventListener('input', () => {
      num.value = fromSlider(p, Number(slider.value));
    });
    slider.addEventListener('change', () => patchParam(p.key, fromSlider(p, Number(slider.value))));
    num.addEventListener('change', () => {
      const text = num.value.trim();
      const v = Number(text);
      // Anything that is not a number goes to the server as typed, so its
      // message (not ours) is what the user sees.
      patchParam(p.key, text !== '' && Number.isFinite(v) ? v : text);
    });
  }
}

/** Shows the server's parameters; a field being edited is left alone unless `force`. */
export function showParams(params, force = false) {
  if (!params) return;
  client.params = params;
  for (const p of PARAMS) {
    const num = $(`num-${p.key}`);
    if (force || document.activeElement !== num) num.value = Number(params[p.key].toPrecision(6));
    $(`slider-${p.key}`).value = toSlider(p, params[p.key]);
  }
  const sel = $('scheme-select');
  if (sel.dataset.schemes !== params.schemes.join(',')) {
    // The schemes, then the two presets of the step (values '@paper',
    // '@policy'), which PATCH a scheme and a Δt together.
    const presets = document.createElement('optgroup');
    presets.label = 'step';
    presets.append(new Option('paper: RK4 ωΔt 0.1', '@paper'), new Option('scene policy', '@policy'));
    sel.replaceChildren(...params.schemes.map((s) => new Option(s, s)), presets);
    sel.dataset.schemes = params.schemes.join(',');
  }
  sel.value = params.scheme;
  const label = policyLabel(params);
  sel.querySelector('option[value="@policy"]').textContent = label;
  $('btn-policy').textContent = label;
  $('btn-paper').disabled = client.viewOnly || !presetPatch('paper', params);
  $('btn-policy').disabled = client.viewOnly || !presetPatch('policy', params);
  // dt_limit is null (JSON for ∞) when nothing is integrated (every vertex pinned).
  $('num-dt').title = finite(params.dt_limit) ? `stability limit ${params.dt_limit.toExponential(3)} s` : 'no stability limit';
}

/** The panel's part of a new scene summary (GET or POST /api/scene). */
export function showScene(info) {
  $('scene-desc').textContent = info.description || '';
  const sel = $('scene-select');
  if ([...sel.options].some((o) => o.value === info.name)) sel.value = info.name;
  showParams(info.params);
}

export async function loadSceneList() {
  try {
    const names = await api('GET', '/scenes');
    const sel = $('scene-select');
    sel.replaceChildren(...names.map((n) => new Option(n, n)));
    if (client.sceneName) sel.value = client.sceneName;
  } catch (e) {
    showError(`listing scenes failed: ${e.message}`);
  }
}

async function patchParam(key, value) {
  return patchParams({ [key]: value }, key);
}

/** A step preset ('paper' or 'policy', step.js): its scheme and Δt in one PATCH. */
async function applyPreset(which) {
  const body = presetPatch(which, client.params);
  if (body) await patchParams(body, 'scheme');
  else showError(`the server's parameters do not say how to apply the ${which} step`, 'scheme');
}

async function patchParams(body, key) {
  try {
    const params = await api('PATCH', '/params', body);
    clearError();
    showParams(params, true);
  } catch (e) {
    showError(e.message, e.field || key);
    // Show what the server really runs with.
    try {
      showParams(await api('GET', '/params'), true);
    } catch {
      // connection trouble: the reconnect logic reports it
    }
  }
}

async function control(body) {
  try {
    const stats = await api('POST', '/control', body);
    clearError();
    showStats(stats);
  } catch (e) {
    showError(e.message, e.field);
  }
}

/** Disables every control (`[data-control]`) and shows the badge in view-only mode. */
function showAccess(viewOnly, reason) {
  client.viewOnly = viewOnly;
  for (const el of document.querySelectorAll('[data-control]')) el.disabled = viewOnly;
  const badge = $('access-badge');
  badge.hidden = !viewOnly;
  badge.title = viewOnly
    ? `${reason || 'the server refuses control'}. Open the URL with ?token=… that drape serve printed to control.`
    : '';
  document.body.classList.toggle('view-only', viewOnly);
}

/**
 * Wires the panel. `onSceneLoaded(info)` is called with the summary of a
 * scene picked here.
 */
export function initPanel(onSceneLoaded) {
  buildParamRows();
  $('btn-play').onclick = () => control({ action: 'play' });
  $('btn-pause').onclick = () => control({ action: 'pause' });
  $('btn-reset').onclick = () => control({ action: 'reset' });
  $('btn-step').onclick = () => {
    // One output frame's worth of steps at the scene's output rate, so a
    // step is visible.
    const dt = client.params ? client.params.dt : null;
    control({ action: 'step', steps: stepsPerFrame(client.fps, dt) });
  };
  $('btn-wire').onclick = () => setWireframe(!client.wireframe);
  window.addEventListener('keydown', (ev) => {
    const t = ev.target;
    if (t instanceof HTMLInputElement || t instanceof HTMLSelectElement) return;
    if (ev.key === 'w' || ev.key === 'W') setWireframe(!client.wireframe);
    if (ev.key === ' ' && !client.viewOnly) {
      ev.preventDefault();
      control({ action: client.stats && client.stats.running ? 'pause' : 'play' });
    }
  });
  $('scheme-select').addEventListener('change', (ev) => {
    const v = ev.target.value;
    if (v === '@paper' || v === '@policy') applyPreset(v.slice(1));
    else patchParam('scheme', v);
  });
  $('btn-paper').onclick = () => applyPreset('paper');
  $('btn-policy').onclick = () => applyPreset('policy');
  $('scene-select').addEventListener('change', async (ev) => {
    try {
      const info = await api('POST', '/scene', { name: ev.target.value });
      clearError();
      onSceneLoaded(info);
      clearPlot();
    } catch (e) {
      showError(e.message, e.field);
      // A refused load leaves the picker showing the scene that still runs.
      if (client.sceneName) ev.target.value = client.sceneName;
    }
  });
  onAccessChange(showAccess);
}
