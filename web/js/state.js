// The client's observable state: one object, also `window.drapeClient`, that
// the modules update and the browser tests read.

export const client = {
  connected: false,
  sceneGen: null,
  sceneName: null,
  nVerts: 0,
  /** The scene's output rate (frames per second of simulated time). */
  fps: null,
  framesReceived: 0,
  /** Kind of the last frame drawn: 1 (f32), 2 (compact) or 3 (packed). */
  frameKind: null,
  lastStep: -1,
  lastSimTime: 0,
  stats: null,
  params: null,
  wireframe: false,
  // Access (issue 17): a token was given, and whether controls are refused.
  hasToken: false,
  viewOnly: false,
  // Flow slice: does the current scene have a fluid, how many flow_slice
  // messages arrived, what the plane shows now (null: nothing), and whether
  // it is drawn.
  hasFluid: false,
  flowMessages: 0,
  flow: null,
  flowVisible: false,
};

export const $ = (id) => document.getElementById(id);

export const finite = (v) => typeof v === 'number' && Number.isFinite(v);

/** Most steps one `POST /api/control {"action":"step"}` may ask for (the server's cap). */
export const MAX_MANUAL_STEPS = 100000;

/**
 * Steps in one output frame of the scene: round(1 / (fps · Δt)), at least 1,
 * as the server's `Session::steps_per_frame` counts them, so the Step button
 * advances the picture by one frame. Without a usable fps or Δt, one step.
 */
export function stepsPerFrame(fps, dt) {
  if (!finite(fps) || !finite(dt) || fps <= 0 || dt <= 0) return 1;
  return Math.min(Math.max(1, Math.round(1 / (fps * dt))), MAX_MANUAL_STEPS);
}
