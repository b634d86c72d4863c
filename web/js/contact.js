// The "contact" row (scenes with a collision stage: the share of the step
// spent in collision and the contacts per step over the last ≈ 1 s) and what
// limits the speed (the real-time badge's tooltip and the line under it),
// from the stats' `collision` and `step_split` objects (docs/server.md).
// The functions that shape text are pure; `showContact` writes the page.

import { $, finite } from './state.js';

/** "93 %", "0.4 %", "<0.1 %". Pure. */
export function percent(x) {
  if (!finite(x)) return '–';
  const p = 100 * x;
  if (p > 0 && p < 0.1) return '<0.1 %';
  return `${p < 9.95 && p > 0 ? p.toFixed(1) : Math.round(p)} %`;
}

/** A count per step: "464", "3.5", "0". Pure. */
export function perStep(x) {
  if (!finite(x)) return '–';
  if (x === 0) return '0';
  return x >= 100 ? Math.round(x).toLocaleString('en') : x >= 10 ? x.toFixed(0) : x.toFixed(1);
}

/**
 * The contact row's text: null when the scene has no collision stage (the
 * row is hidden), "measuring…" until the server closed a window, else the
 * share of the step spent in collision, "97 % of the step". Pure.
 */
export function contactText(s) {
  const c = s && s.collision;
  if (!c || typeof c !== 'object') return null;
  const r = c.recent;
  if (!r || typeof r !== 'object') return 'measuring…';
  return `${percent(r.share)} of the step`;
}

/**
 * The contact row's lines under it: contacts per step, then the split
 * between obstacles and the self-collision ("789 contacts/step",
 * "obstacles 3.5 % · 325/step", "self 93 % · 464/step", with the crossings
 * the continuous check caught when there were any); [] when unknown. Pure.
 */
export function contactDetail(s) {
  const c = s && s.collision;
  const r = c && c.recent;
  if (!r || typeof r !== 'object') return [];
  const lines = [
    `${perStep(r.contacts_per_step)} contacts/step`,
    `obstacles ${percent(r.obstacle_share)} · ${perStep(r.obstacle_contacts_per_step)}/step`,
  ];
  if (c.self_collision) {
    const ccd = finite(r.ccd_hits_per_step) && r.ccd_hits_per_step > 0 ? ` · ${perStep(r.ccd_hits_per_step)} crossings/step` : '';
    lines.push(`self ${percent(r.self_share)} · ${perStep(r.self_contacts_per_step)}/step${ccd}`);
  }
  return lines;
}

/** Below this share of wall time spent stepping, the step is not what limits. */
const STEPPING_BOUND = 0.8;

/**
 * What limits the speed, from `step_split` (null-safe): "" while paused or
 * with nothing measured; when the scene keeps up "keeps up" (with the
 * collision or fluid share of the step when the scene has one); when it is
 * behind the stage that takes most of the step ("limited by self-collision
 * (93 % of the step)"), or, when the sim thread spends under 80 % of its
 * time stepping, that the time goes elsewhere. `keeps` is the badge's
 * verdict (true, false, or null when paused). Pure.
 */
export function limitText(s, keeps) {
  if (!s || !s.running || keeps === null || keeps === undefined) return '';
  const sp = s.step_split;
  if (!sp || typeof sp !== 'object') return keeps ? 'keeps up' : 'behind: measuring where the time goes…';
  const stages = [
    ['self-collision', sp.self_share],
    ['obstacle contact', sp.obstacle_share],
    ['the fluid', sp.fluid_share],
    ['the fabric step (springs, integrator)', sp.fabric_share],
  ].filter(([, v]) => finite(v));
  if (keeps) {
    const notes = [];
    if (finite(sp.collision_share)) notes.push(`collision ${percent(sp.collision_share)}`);
    if (finite(sp.fluid_share)) notes.push(`fluid ${percent(sp.fluid_share)}`);
    return notes.length ? `keeps up (${notes.join(', ')} of the step)` : 'keeps up';
  }
  if (finite(sp.stepping_share) && sp.stepping_share < STEPPING_BOUND) {
    return `behind; the solver steps only ${percent(sp.stepping_share)} of the time (the rest: waiting for a core, output, commands)`;
  }
  if (!stages.length) return 'behind';
  const [name, share] = stages.reduce((a, b) => (b[1] > a[1] ? b : a));
  return `limited by ${name} (${percent(share)} of the step)`;
}

/** Writes the contact row and the limit line and tooltip of the badge. */
export function showContact(s, keeps) {
  const text = contactText(s);
  $('st-contact-row').hidden = text === null;
  $('st-contact').textContent = text || '';
  $('st-contact-sub').textContent = contactDetail(s).join('\n');
  const limit = limitText(s, keeps);
  $('st-limit').textContent = limit;
  $('st-rt').title = limit ? `what limits the speed: ${limit}` : '';
}
