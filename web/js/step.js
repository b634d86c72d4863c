// The step presets next to the scheme menu: the paper's RK4 at ωΔt = 0.1,
// one click away, and back to the scene file's own step policy (scheme
// "auto" by a tolerance, or its fixed scheme and ωΔt). Pure functions of the
// `GET /api/params` answer; panel.js sends what they return.

import { finite } from './state.js';

/** The paper's step (Li et al. 2013): RK4 at ω_max·Δt = 0.1. */
export const PAPER_OMEGA_DT = 0.1;

/**
 * The `PATCH /api/params` body of a preset: `'paper'` → RK4 at
 * Δt = 0.1 / ω_max; `'policy'` → the scheme and Δt of the server's
 * `scene_step_policy`. Null when the params do not say enough (an older
 * server, or ω_max unknown).
 */
export function presetPatch(which, params) {
  if (!params) return null;
  if (which === 'paper') {
    return finite(params.omega_max) && params.omega_max > 0
      ? { scheme: 'rk4', dt: PAPER_OMEGA_DT / params.omega_max }
      : null;
  }
  const sp = params.scene_step_policy;
  if (which === 'policy' && sp && typeof sp.scheme === 'string' && finite(sp.dt) && sp.dt > 0) {
    return { scheme: sp.scheme, dt: sp.dt };
  }
  return null;
}

/** A tolerance as a short number: 1e-4, 2.5e-6. */
function shortNumber(v) {
  const [m, e] = v.toExponential(2).split('e');
  return `${m.replace(/\.?0+$/, '')}e${Number(e)}`;
}

/**
 * The label of the "back to the policy" choice: "auto (tolerance 1e-4)" for
 * a scene choosing by tolerance, "scene file: rk4 ωΔt 0.100" otherwise.
 */
export function policyLabel(params) {
  const sp = params && params.scene_step_policy;
  if (!sp || typeof sp.scheme !== 'string') return 'scene policy';
  if (sp.source === 'auto' && finite(sp.tolerance)) return `auto (tolerance ${shortNumber(sp.tolerance)})`;
  return finite(sp.omega_dt) ? `scene file: ${sp.scheme} ωΔt ${sp.omega_dt.toFixed(3)}` : `scene file: ${sp.scheme}`;
}
