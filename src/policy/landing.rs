//! When the pending actions land under a random action delay (issue 15; docs/design.md
//! §1.4): what SMBS samples besides the model's steps.
//!
//! Under an i.i.d. action delay `E` with revealed timestamps the agent holds `x_k` and knows,
//! for each pending action, when it was sent ([`ActionLanding`]); none of them had landed
//! when `x_k` was produced, since the environment applies the newest landed action. So each
//! pending action's delay is `E` conditioned on not having landed before tick 0, and the
//! delays are independent. One sampled future draws them, and the delay of the action being
//! chosen, then replays the environment's rule tick by tick: the newest-sent action that has
//! landed applies, else the last one holds. The chosen action applies at tick
//! `ticks_behind + E_t`; the state it meets there is where `q*` is evaluated. The chosen
//! action matters only if it applies at all, and a later action that lands first makes it
//! stale; so `E_t` is drawn given that it applies, with the later delays i.i.d. from the
//! same law (what the later actions will be, SMBS, as under a constant delay, does not plan).
//!
//! A draw whose conditioned law is a point mass takes no random number, so a delay of zero
//! variance samples exactly the constant delay's path, with the same random stream.
//!
//! [`LandingLaw::belief`] is the same future exactly, for the exact belief on a tabular
//! task: a forward pass over `(s, m)` tick by tick, `m` the number of pending actions
//! applied or superseded so far. Given `m`, the ones after it have not landed yet, and
//! nothing more is known of them (the delays are independent), so `m` moves by their
//! hazards: the newest of them landing at this tick takes over. The belief is the mixture,
//! over the chosen action's delay given that it applies, of the state at its tick.

use super::exact::{Belief, ExactBelief};
use crate::env::{ActionLanding, DelayProcess, PendingLanding};
use crate::error::{Result, mismatch};
use crate::rng::{Rng, RngExt};

/// One draw from unnormalised `weights` over delays; a single positive weight (a point
/// mass) takes no random number; `None` when every weight is 0.
fn draw(weights: impl Iterator<Item = (usize, f64)>, rng: &mut Rng) -> Option<usize> {
    let support: Vec<(usize, f64)> = weights.filter(|&(_, w)| w > 0.0).collect();
    match support.as_slice() {
        [] => None,
        [(e, _)] => Some(*e),
        _ => {
            let mut u = rng.random::<f64>() * support.iter().map(|&(_, w)| w).sum::<f64>();
            for &(e, w) in &support {
                if u < w {
                    return Some(e);
                }
                u -= w;
            }
            support.last().map(|&(e, _)| e)
        }
    }
}

/// One landing time per pending action, or an error.
fn check_lengths(landing: &ActionLanding, pending: &[usize]) -> Result<()> {
    if landing.pending.len() != pending.len() {
        return Err(mismatch(format!(
            "{} pending actions but landing times for {}",
            pending.len(),
            landing.pending.len()
        )));
    }
    Ok(())
}

/// A point mass at `tick`.
fn point(tick: usize) -> Vec<f64> {
    let mut law = vec![0.0; tick + 1];
    law[tick] = 1.0;
    law
}

/// The law of an i.i.d. action delay, `P(E = e)` for `e = 0..=max`.
#[derive(Clone, Debug, PartialEq)]
pub struct LandingLaw {
    probs: Vec<f64>,
}

impl LandingLaw {
    /// The law of `process` when it is random and i.i.d. (uniform or a table); `None` for a
    /// constant delay (the pending actions then land one a tick, in order) and for a Markov
    /// walk, whose delays are not independent.
    pub fn new(process: &DelayProcess) -> Option<Self> {
        match process {
            DelayProcess::Uniform { .. } | DelayProcess::Table(_) if process.constant().is_none() => {
                Some(Self { probs: process.probabilities() })
            }
            _ => None,
        }
    }

    /// A delay `E ≥ lo` drawn from the law conditioned on that. An overdue action (no
    /// mass at `lo` or above: the policy meets a delay it was not built for) lands at once,
    /// `E = lo`.
    fn draw_at_least(&self, lo: usize, rng: &mut Rng) -> usize {
        draw(self.probs.iter().copied().enumerate().skip(lo), rng).unwrap_or(lo)
    }

    /// The chosen action's delay, given that it applies at all. An action delayed `e` is
    /// stale when one sent `i` steps later lands first (`i + E' ≤ e`; the newer wins a
    /// tie), so with the later delays i.i.d. from the law it applies with probability
    /// `∏_{j<e} P(E > j)`, and the law is weighted by that.
    fn draw_applying(&self, rng: &mut Rng) -> usize {
        draw(self.applying_weights().into_iter().enumerate(), rng).unwrap_or(0)
    }

    /// `P(E = e) · ∏_{j<e} P(E > j)`: the chosen action's delay law weighted by the chance
    /// that it applies, unnormalised.
    fn applying_weights(&self) -> Vec<f64> {
        let (mut survive, mut below) = (1.0, 0.0);
        self.probs
            .iter()
            .map(|&p| {
                let w = p * survive;
                below += p;
                survive *= (1.0 - below).max(0.0);
                w
            })
            .collect()
    }

    /// The law of each pending action's landing tick, `P(ℓ = τ)` for `τ = 0..`: a fill
    /// action's fixed tick, or a sent one's `behind − ago + E` given `E ≥ ago − behind`.
    fn landing_ticks(&self, landing: &ActionLanding) -> Vec<Vec<f64>> {
        let behind = landing.ticks_behind;
        landing
            .pending
            .iter()
            .map(|l| match *l {
                PendingLanding::Fixed { tick } => point(tick),
                PendingLanding::Sent { ago } => {
                    let lo = ago.saturating_sub(behind);
                    let tail: f64 = self.probs.iter().skip(lo).sum();
                    if tail <= 0.0 {
                        return point((behind + lo).saturating_sub(ago));
                    }
                    let mut law = vec![0.0; behind + self.probs.len()];
                    for (e, &p) in self.probs.iter().enumerate().skip(lo) {
                        law[behind + e - ago] += p / tail;
                    }
                    law
                }
            })
            .collect()
    }

    /// The chosen action's delay given that it applies (see [`LandingLaw::draw_applying`]),
    /// normalised.
    fn applying(&self) -> Vec<f64> {
        let mut w = self.applying_weights();
        let total: f64 = w.iter().sum();
        w.iter_mut().for_each(|x| *x /= total);
        w
    }

    /// The exact distribution of the state the chosen action applies in, from the held
    /// `state` with its `pending` actions and what is known of their landing, through
    /// `exact`'s table. See the module docs.
    pub fn belief(
        &self,
        exact: &ExactBelief,
        state: usize,
        pending: &[usize],
        landing: &ActionLanding,
    ) -> Result<Belief> {
        check_lengths(landing, pending)?;
        let n = exact.table().n_states();
        let lands = self.landing_ticks(landing);
        let applying = self.applying();
        // `joint[m][s]`: `P(x_τ = s, m applied or superseded, not ended)`.
        let mut joint = vec![vec![0.0; n]; pending.len() + 1];
        joint[0][state] = 1.0;
        let mut ended = 0.0;
        let mut out = Belief { probs: vec![0.0; n], ended: 0.0 };
        let last = landing.ticks_behind + applying.len() - 1;
        for tick in 0..=last {
            // The chosen action applies at this tick with its weight: the state is x_tick.
            if let Some(&w) = tick.checked_sub(landing.ticks_behind).and_then(|e| applying.get(e))
                && w > 0.0
            {
                for row in &joint {
                    out.probs.iter_mut().zip(row).for_each(|(acc, p)| *acc += w * p);
                }
                out.ended += w * ended;
            }
            if tick == last {
                break;
            }
            // Which pending action applies at this tick: hazards of those not landed yet.
            let hazard: Vec<f64> = lands
                .iter()
                .map(|law| {
                    let at_or_after: f64 = law.iter().skip(tick).sum();
                    let now = law.get(tick).copied().unwrap_or(0.0);
                    if at_or_after > 0.0 { now / at_or_after } else { 0.0 }
                })
                .collect();
            let mut next = vec![vec![0.0; n]; pending.len() + 1];
            for (m, row) in joint.iter().enumerate() {
                if row.iter().all(|&p| p == 0.0) {
                    continue;
                }
                // The newest of `m..` landing now takes over: `j` lands, every later one not.
                let mut none_later = 1.0;
                for j in (m..pending.len()).rev() {
                    let p_move = hazard[j] * none_later;
                    if p_move > 0.0 {
                        let mut end = 0.0;
                        let moved = exact.step_distribution(row, pending[j], &mut end);
                        next[j + 1].iter_mut().zip(&moved).for_each(|(acc, q)| *acc += p_move * q);
                        ended += p_move * end;
                    }
                    none_later *= 1.0 - hazard[j];
                }
                if none_later > 0.0 {
                    let action = if m == 0 { landing.held_action } else { pending[m - 1] };
                    let mut end = 0.0;
                    let stayed = exact.step_distribution(row, action, &mut end);
                    next[m].iter_mut().zip(&stayed).for_each(|(acc, q)| *acc += none_later * q);
                    ended += none_later * end;
                }
            }
            joint = next;
        }
        Ok(out)
    }

    /// One sampled future's actions, tick by tick from the held state to the tick before
    /// the chosen action applies, into `out` (cleared first). `pending` are the pending
    /// actions, `landing` what is known of them.
    pub fn sample_ticks(
        &self,
        landing: &ActionLanding,
        pending: &[usize],
        rng: &mut Rng,
        out: &mut Vec<usize>,
    ) -> Result<()> {
        let behind = landing.ticks_behind;
        let ticks = self.ticks_by(landing, pending, |lo| self.draw_at_least(lo, rng))?;
        replay(landing, pending, &ticks, behind + self.draw_applying(rng), out);
        Ok(())
    }

    /// The most likely future's actions (Delayed-Q's): each delay at the mode of its law,
    /// the chosen action's given that it applies; ties go to the shorter delay.
    pub fn most_likely_ticks(&self, landing: &ActionLanding, pending: &[usize], out: &mut Vec<usize>) -> Result<()> {
        let mode = |law: &mut dyn Iterator<Item = (usize, f64)>, fallback: usize| {
            law.fold(None, |best: Option<(usize, f64)>, (e, p)| match best {
                Some((_, b)) if b >= p => best,
                _ if p > 0.0 => Some((e, p)),
                _ => best,
            })
            .map_or(fallback, |(e, _)| e)
        };
        let ticks =
            self.ticks_by(landing, pending, |lo| mode(&mut self.probs.iter().copied().enumerate().skip(lo), lo))?;
        let applies = mode(&mut self.applying().into_iter().enumerate(), 0);
        replay(landing, pending, &ticks, landing.ticks_behind + applies, out);
        Ok(())
    }

    /// Each pending action's landing tick, with a sent one's delay from `delay(lo)`, a
    /// delay of at least `lo` (never before tick 0: it had not landed then).
    fn ticks_by(
        &self,
        landing: &ActionLanding,
        pending: &[usize],
        mut delay: impl FnMut(usize) -> usize,
    ) -> Result<Vec<usize>> {
        check_lengths(landing, pending)?;
        let behind = landing.ticks_behind;
        Ok(landing
            .pending
            .iter()
            .map(|l| match *l {
                PendingLanding::Fixed { tick } => tick,
                // Sent at tick `behind − ago`; it lands at that plus E.
                PendingLanding::Sent { ago } => (behind + delay(ago.saturating_sub(behind))).saturating_sub(ago),
            })
            .collect())
    }
}

/// The environment's rule replayed over given landing ticks: at each tick up to
/// `applies_at`, the newest-sent pending action that has landed applies, else the held one.
fn replay(landing: &ActionLanding, pending: &[usize], ticks: &[usize], applies_at: usize, out: &mut Vec<usize>) {
    out.clear();
    // `newest`: how many of the pending actions (oldest first) have been superseded or
    // applied; the one applying is `pending[newest - 1]`, or the held action.
    let mut newest = 0;
    for tick in 0..applies_at {
        if let Some(j) = (newest..ticks.len()).rev().find(|&j| ticks[j] <= tick) {
            newest = j + 1;
        }
        out.push(if newest == 0 { landing.held_action } else { pending[newest - 1] });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, seeded};

    /// A law of one point plans the constant delay's path: the pending actions one a tick,
    /// in order, and it takes no random number.
    #[test]
    fn a_point_mass_rolls_the_pending_actions_in_order_without_a_draw() {
        let law = LandingLaw { probs: vec![0.0, 0.0, 1.0] };
        // E = 2, held state 3 ticks old: the 5 pending actions were sent 5..=1 steps ago.
        let landing = ActionLanding {
            held_action: 9,
            ticks_behind: 3,
            pending: (1..=5).rev().map(|ago| PendingLanding::Sent { ago }).collect(),
        };
        let (mut rng, mut twin) = (seeded(1, Stream::Planning), seeded(1, Stream::Planning));
        let mut out = vec![];
        law.sample_ticks(&landing, &[4, 3, 2, 1, 0], &mut rng, &mut out).unwrap();
        assert_eq!(out, [4, 3, 2, 1, 0]);
        assert_eq!(rng.random::<u64>(), twin.random::<u64>(), "a point mass draws nothing");
    }
}
