// The stats table (sim time, steps/s, frames/s received, ω_max·Δt, the
// real-time badge — green when the scene keeps up at ≥ 1× — with the scheme
// and ωΔt stepped with and the step policy's reason, what limits the speed
// and the contact row (contact.js), stability, recording)
// from `{"type":"stats"}` messages and the answers of `POST /api/control`,
// plus the energy plot fed from the same messages.

import { showContact } from './contact.js';
import { plotEnergy } from './plot.js';
import { $, client, finite } from './state.js';

let framesThisSecond = 0;

/** Counts one drawn frame for the "frames/s received" row. */
export function countFrame() {
  framesThisSecond++;
}

/**
 * Which scheme and ωΔt the server steps with, and why, from a stats message
 * and the last known params. Servers that choose the step by a policy
 * (issue 15) say so in `step_policy`: `{"scheme", "omega_dt", "reason"}` (or
 * just a reason string); older servers send neither, and the scheme then
 * comes from the params. Pure.
 * @returns {{scheme: string|null, omegaDt: number|null, reason: string|null}}
 */
export function stepChoice(s, params) {
  const policy = s && s.step_policy;
  const fromPolicy = policy && typeof policy === 'object' ? policy : {};
  const pick = (...vs) => vs.find((v) => v !== undefined && v !== null);
  const scheme = pick(fromPolicy.scheme, s && s.scheme, params && params.scheme);
  const omegaDt = pick(fromPolicy.omega_dt, s && s.omega_dt, params && params.omega_dt);
  const reason = typeof policy === 'string' ? policy : pick(fromPolicy.reason);
  return {
    scheme: typeof scheme === 'string' ? scheme : null,
    omegaDt: finite(omegaDt) ? omegaDt : null,
    reason: typeof reason === 'string' && reason ? reason : null,
  };
}

/**
 * Whether the scene keeps up with wall time: true when it runs at ≥ 1× (in
 * real-time pacing the server's `keeping_real_time`, which allows the
 * measuring window's jitter; in fast pacing the factor itself), false when
 * it falls behind, null when paused or not yet measured. Pure.
 */
export function keepsUp(s) {
  if (!s || !s.running) return null;
  if (s.pacing === 'fast') return finite(s.real_time_factor) ? s.real_time_factor >= 1 : null;
  return typeof s.keeping_real_time === 'boolean' ? s.keeping_real_time : null;
}

/**
 * The real-time badge: "keeps up (×1.02)" or "behind (×0.27)", ", fast"
 * when not paced, "–" when paused. Pure.
 */
export function realTimeText(s) {
  if (!s.running) return '–';
  const verdict = keepsUp(s) === false ? 'behind' : 'keeps up';
  if (!finite(s.real_time_factor)) return verdict;
  return `${verdict} (×${s.real_time_factor.toFixed(2)}${s.pacing === 'fast' ? ', fast' : ''})`;
}

/** The badge's class: green at ≥ 1×, amber behind, plain when paused. Pure. */
export function realTimeClass(s) {
  const k = keepsUp(s);
  return k === null ? 'badge' : k ? 'badge good' : 'badge warn';
}

/** The step part of the "real time" row: "rk4 · ωΔt 0.100" ("" when unknown). */
export function choiceText(s, params) {
  const c = stepChoice(s, params);
  if (!c.scheme) return '';
  return c.omegaDt !== null ? `${c.scheme} · ωΔt ${c.omegaDt.toFixed(3)}` : c.scheme;
}

export function showStats(s) {
  client.stats = s;
  $('st-time').textContent = `${s.time.toFixed(3)} s`;
  $('st-sps').textContent = s.running ? Math.round(s.steps_per_second).toLocaleString('en') : 'paused';
  const limit = finite(s.dt_limit) ? s.omega_max * s.dt_limit : NaN;
  $('st-wdt').textContent = `${s.omega_dt.toFixed(4)}${Number.isFinite(limit) ? ` / ${limit.toFixed(3)}` : ''}`;
  const rt = $('st-rt');
  rt.textContent = realTimeText(s);
  rt.className = realTimeClass(s);
  $('st-choice').textContent = choiceText(s, client.params);
  const { reason } = stepChoice(s, client.params);
  rt.closest('td').title = reason ? `step choice: ${reason}` : '';
  $('st-policy').textContent = reason ? `step choice: ${reason}` : '';
  $('st-policy').hidden = !reason;
  const badge = $('st-stable');
  if (!s.stable) {
    // The fluid-box stop is a deliberate stop, not an instability.
    badge.textContent = /fluid box/.test(s.trip || '') ? 'stopped' : 'blew up';
    badge.className = 'badge bad';
    badge.title = s.trip || '';
  } else if (s.pacing === 'realtime' && s.running && !s.keeping_real_time) {
    badge.textContent = 'stable, behind real time';
    badge.className = 'badge warn';
  } else {
    badge.textContent = 'stable';
    badge.className = 'badge good';
  }
  showContact(s, keepsUp(s));
  showRecording(s);
  plotEnergy(s);
}

/**
 * The recording row: the file being written, or why the recorder stopped
 * (an error, or a size cap the server reports in `record_error`); hidden
 * when there is neither.
 */
function showRecording(s) {
  const text = recordingText(s);
  $('st-rec-row').hidden = text === null;
  $('st-rec').textContent = text || '';
  $('st-rec').className = s.record_error ? 'bad-text' : '';
}

/** The recording row's text, null when there is nothing to say. Pure. */
export function recordingText(s) {
  if (typeof s.record_error === 'string' && s.record_error) return `stopped: ${s.record_error}`;
  if (typeof s.recording === 'string' && s.recording) return s.recording;
  return null;
}

/** Starts the once-a-second "frames/s received" counter. */
export function initStats() {
  setInterval(() => {
    $('st-fps').textContent = String(framesThisSecond);
    framesThisSecond = 0;
  }, 1000);
}
