// The energy plot: kinetic, potential and total energy of the last
// PLOT_SAMPLES stats messages, on one linear axis.

import { $ } from './state.js';

const PLOT_SAMPLES = 400;
const plot = [];

/** Forgets the history (a new scene). */
export function clearPlot() {
  plot.length = 0;
}

/** Adds the energies of one stats message `s` (once per sim time) and redraws. */
export function plotEnergy(s) {
  if (plot.length && s.time < plot[plot.length - 1].t) plot.length = 0; // reset or new scene
  if (!plot.length || s.time !== plot[plot.length - 1].t) {
    plot.push({ t: s.time, k: s.energy.kinetic, p: s.energy.potential, e: s.energy.total });
    if (plot.length > PLOT_SAMPLES) plot.shift();
    drawPlot();
  }
}

function drawPlot() {
  const c = $('energy-plot');
  const g = c.getContext('2d');
  g.clearRect(0, 0, c.width, c.height);
  if (plot.length < 2) return;
  let lo = Infinity;
  let hi = -Infinity;
  for (const s of plot) {
    lo = Math.min(lo, s.k, s.p, s.e);
    hi = Math.max(hi, s.k, s.p, s.e);
  }
  if (!(hi > lo)) {
    hi = lo + 1e-12;
  }
  const pad = 0.05 * (hi - lo);
  lo -= pad;
  hi += pad;
  const t0 = plot[0].t;
  const t1 = plot[plot.length - 1].t;
  const x = (t) => ((t - t0) / Math.max(t1 - t0, 1e-12)) * (c.width - 4) + 2;
  const y = (v) => c.height - 2 - ((v - lo) / (hi - lo)) * (c.height - 4);
  for (const [key, color] of [
    ['k', '#f28e2b'],
    ['p', '#59a14f'],
    ['e', '#e6e8ec'],
  ]) {
    g.strokeStyle = color;
    g.lineWidth = 1.5;
    g.beginPath();
    plot.forEach((s, i) => (i ? g.lineTo(x(s.t), y(s[key])) : g.moveTo(x(s.t), y(s[key]))));
    g.stroke();
  }
  g.fillStyle = '#9aa3b2';
  g.font = '10px sans-serif';
  g.fillText(`${hi.toExponential(2)} J`, 4, 10);
  g.fillText(`${lo.toExponential(2)} J`, 4, c.height - 4);
}
