//! The filter's kinetic clock (session 12): which listed pairs can be left
//! asleep this step, their verdict known without looking at them.
//!
//! The filter looks at a chain of states: each step's start x₀ and its end
//! x₁ before any correction. Per vertex, `q` sums, at each filter pass,
//! |x₀ − x₁'| + |x₁ − x₀ − c| (x₁' the previous pass's end, c the step's
//! mean displacement); the clock Γ sums the largest of those increments.
//! Every vertex, less the running sum of the c (a common translation, under
//! which distances do not change), has moved between two states of the
//! chain by at most its change of `q`, and by at most the change of Γ. So
//! the distance of a pair changes, from a pass where it was looked at to a
//! later one, by at most m = min(2ΔΓ, Σ Δq over its four vertices) (each
//! primitive moved by at most its largest vertex move).
//!
//! A look at a pair that passed the box test but was not kept records a
//! lower bound L of its end distance (the exact distance or the cache's
//! bound; a pair that fails the box test is not put to sleep: that test
//! costs less than a sleep). The filter keeps a pair
//! when its boxes overlap and it is closer than 2h at x₁ or within
//! 2δ + h/4 at x₀ (δ the largest displacement of its vertices this step,
//! at most the step's `d_max`). While m < L − 2h − slack the pair is more
//! than 2h apart at both states of the pass, so (when 2 d_max + h/4 ≤ 2h,
//! checked per pass) it is not kept whatever its boxes do: it sleeps, its
//! verdict "not kept" without a look. The clock is checked first (nothing
//! of the pair read), then its vertices' sums.
//!
//! That is the verdict a look would give, so the sweeps see the same pairs
//! and the run the same bits; a sleeping pair's cache is not refreshed,
//! which only changes what a later look costs. Kept pairs are looked at
//! every step (a kept pair's distances feed the sweeps' skips). A NaN
//! anywhere makes the comparisons false: the pair is looked at. Non-finite
//! motion makes Γ NaN, and the clock restarts (every pair woken) at the
//! next pass.

use super::filter::CACHE_SLACK;
use crate::sim::vec3::{add, at, norm, scale, sub};

/// One listed pair's sleep: `key`, the clock Γ at which it must be looked
/// at again (its clock at the last look plus half its budget), and `thr`,
/// the sum of its vertices' `q` at which it must (their sum then plus the
/// budget); the budget is L − 2h − slack, L the lower bound of its end
/// distance found at that look.
#[derive(Debug, Clone, Copy)]
pub(super) struct Wake {
    key: f64,
    thr: f64,
}

impl Wake {
    /// A pair that must be looked at.
    pub(super) const NONE: Wake = Wake {
        key: f64::NEG_INFINITY,
        thr: f64::NEG_INFINITY,
    };
}

/// The clock at one filter pass.
#[derive(Debug, Clone, Copy)]
pub(super) struct Clock {
    gamma: f64,
    /// Pairs may sleep this pass (2 d_max + h/4 ≤ 2h).
    on: bool,
    h: f64,
}

impl Clock {
    /// Whether the pair is asleep: by the clock alone (nothing else read),
    /// else, if it has a budget, by the motion sums of its vertices
    /// (`idx`, read only then).
    #[inline]
    pub(super) fn asleep(&self, w: &Wake, q: &[f64], idx: impl FnOnce() -> [usize; 4]) -> bool {
        self.on
            && (w.key > self.gamma
                || (w.thr > f64::NEG_INFINITY && idx().iter().map(|&i| q[i]).sum::<f64>() < w.thr))
    }

    /// The sleep of a pair just looked at and not kept, `lower` a lower
    /// bound of its end distance (a pair that cannot sleep is not asked
    /// about its vertices).
    #[inline]
    pub(super) fn wake(&self, q: &[f64], idx: [usize; 4], lower: f64) -> Wake {
        let budget = lower - 2.0 * self.h - CACHE_SLACK * self.h;
        if budget > 0.0 {
            Wake {
                key: self.gamma + 0.5 * budget,
                thr: idx.iter().map(|&i| q[i]).sum::<f64>() + budget,
            }
        } else {
            Wake::NONE
        }
    }
}
/// The clock's state, kept by the `SelfCollider` across steps.
#[derive(Debug, Clone, Default)]
pub(super) struct Sleep {
    gamma: f64,
    /// Per vertex (see the module doc).
    pub(super) q: Vec<f64>,
    /// The end-of-step positions the last pass saw.
    x_seen: Vec<f64>,
    /// Off: every pair is looked at (only to compare and to measure).
    pub(super) off: bool,
}

impl Sleep {
    /// Advances the clock over this pass's states (`xp` the step's start,
    /// `x` its end, `disp` |x − xp| per vertex) and returns it; `restart`
    /// says the caller must wake every listed pair (the clock restarted:
    /// the vertex count changed or the motion was not finite).
    pub(super) fn tick(&mut self, x: &[f64], xp: &[f64], disp: &[f64], h: f64) -> (Clock, bool) {
        let n = x.len() / 3;
        let restart = self.x_seen.len() != x.len() || self.gamma.is_nan();
        if restart {
            self.gamma = 0.0;
            self.q.clear();
            self.q.resize(n, 0.0);
            self.x_seen.clear();
            self.x_seen.extend_from_slice(xp);
        }
        let mut mean = [0.0; 3];
        for i in 0..n {
            mean = add(mean, sub(at(x, i), at(xp, i)));
        }
        let mean = scale(mean, 1.0 / n.max(1) as f64);
        // NaN-propagating maximum (`f64::max` drops NaN).
        let nan_max = |m: f64, v: f64| if v > m || v.is_nan() { v } else { m };
        let mut moved = 0.0;
        for i in 0..n {
            let dq = norm(sub(at(xp, i), at(&self.x_seen, i))) + norm(sub(sub(at(x, i), at(xp, i)), mean));
            self.q[i] += dq;
            moved = nan_max(moved, dq);
        }
        self.gamma += moved;
        self.x_seen.clear();
        self.x_seen.extend_from_slice(x);
        let d_max = disp.iter().copied().fold(0.0, nan_max);
        let reach = 2.0 * d_max + super::CCD_MARGIN * h;
        let clock = Clock {
            gamma: self.gamma,
            on: !self.off && reach <= 2.0 * h,
            h,
        };
        (clock, restart)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::collide::narrow::closest_on_triangle;

    #[test]
    fn a_sleeping_pair_is_more_than_twice_the_thickness_apart() {
        // Random vertex–triangle pairs moving by random steps plus a large
        // common drift: every pass at which a pair put to sleep at its last
        // look is still asleep, its exact distance exceeds 2h at the pass's
        // start and end, and pairs do sleep (the drift alone wakes none).
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let h = 0.01;
        let dist = |x: &[f64]| {
            let p = at(x, 0);
            norm(sub(p, closest_on_triangle(p, at(x, 1), at(x, 2), at(x, 3)).1))
        };
        let idx = [0, 1, 2, 3];
        let (mut asleep, mut passes) = (0, 0);
        for _ in 0..400 {
            let mut x: Vec<f64> = (0..12).map(|_| 0.1 * next()).collect();
            let mut sleep = Sleep::default();
            let mut wake = Wake::NONE;
            let drift = [next(), next(), next()].map(|c| 0.05 * c);
            let amp = 0.004 * (next() + 0.5);
            for _ in 0..30 {
                let xp = x.clone();
                for (k, c) in x.iter_mut().enumerate() {
                    *c += drift[k % 3] + amp * next();
                }
                let disp: Vec<f64> = (0..4).map(|i| norm(sub(at(&x, i), at(&xp, i)))).collect();
                let (clock, _) = sleep.tick(&x, &xp, &disp, h);
                passes += 1;
                if clock.asleep(&wake, &sleep.q, || idx) {
                    asleep += 1;
                    let (d0, d1) = (dist(&xp), dist(&x));
                    assert!(d0 > 2.0 * h && d1 > 2.0 * h, "asleep at {d0}, {d1}");
                } else {
                    wake = clock.wake(&sleep.q, idx, dist(&x));
                }
            }
        }
        assert!(asleep * 4 > passes, "only {asleep} of {passes} passes asleep");
        // A NaN position wakes the pair.
        let mut sleep = Sleep::default();
        let x = vec![0.0; 12];
        let (clock, _) = sleep.tick(&x, &x, &[0.0; 4], h);
        let wake = clock.wake(&sleep.q, idx, 1.0);
        let mut y = x.clone();
        y[0] = f64::NAN;
        let (clock, _) = sleep.tick(&y, &x, &[f64::NAN, 0.0, 0.0, 0.0], h);
        assert!(!clock.asleep(&wake, &sleep.q, || idx));
    }
}
