//! Several surrogates stepped as one: their consensus is the state, their disagreement the
//! uncertainty.

use crate::domain::{Domain, DomainExit};
use crate::surrogate::{check_history, Scratch, Surrogate, SurrogateError, STATE};
use servo_plant::State;

/// Members trained on the same rig (an ensemble of seeds, say) stepped on one shared history.
///
/// Each step every member predicts the next state from the same delay lines; the state moves on
/// to their mean, which every member's lines then hold (in its own normalisation), so the members
/// never drift apart in free run and their spread measures only the one step. The spread is the
/// uncertainty ([`Ensemble::advance`]): where the members were fitted to data they agree, and
/// beyond it they extrapolate each in its own way, which is how model-based RL keeps a policy
/// from exploiting model error (the one-step ensemble disagreement of MOPO and MBPO).
///
/// One member works too (uncertainty 0), though its lines are renormalised each step;
/// [`crate::SurrogateEnvCore::with_ensemble`] steps a one-member ensemble as its surrogate
/// instead, bit for bit.
///
/// # The state of an ensemble episode
///
/// The members' episode states ([`Surrogate`]'s layout) one after the other; every member's
/// first four values are the same observed state, so `state[..4]` is the observation.
#[derive(Debug, Clone, PartialEq)]
pub struct Ensemble {
    members: Vec<Surrogate>,
    /// Where every member is trusted: the intersection of their domains.
    domain: Domain,
    /// The training span of each state `[m, m/s, rad, rad/s]` (member 0's), the unit of the
    /// uncertainty.
    spans: State,
    /// Where member `i`'s episode state starts (`offsets[n]` is the total length).
    offsets: Vec<usize>,
}

/// Buffers for [`Ensemble::advance`].
#[derive(Debug, Clone, PartialEq)]
pub struct EnsembleScratch {
    members: Vec<Scratch>,
    predictions: Vec<State>,
}

impl Ensemble {
    /// Rejects an empty list, and members whose domains do not overlap (trained on different
    /// rigs or ranges). Every member has passed [`Surrogate::new`]'s checks.
    pub fn new(members: Vec<Surrogate>) -> Result<Self, SurrogateError> {
        let Some(first) = members.first() else {
            return Err(SurrogateError::NotThePlant { field: "members", why: "an ensemble needs a member".into() });
        };
        let mut domain = first.domain().clone();
        for m in &members[1..] {
            let d = m.domain();
            for c in 0..STATE {
                domain.state_low[c] = domain.state_low[c].max(d.state_low[c]);
                domain.state_high[c] = domain.state_high[c].min(d.state_high[c]);
            }
            domain.voltage_low = domain.voltage_low.max(d.voltage_low);
            domain.voltage_high = domain.voltage_high.min(d.voltage_high);
        }
        let empty = members.len() > 1
            && ((0..STATE).any(|c| domain.state_low[c] >= domain.state_high[c])
                || domain.voltage_low >= domain.voltage_high);
        if empty {
            return Err(SurrogateError::NotThePlant {
                field: "members",
                why: "the members' domains do not overlap: they were trained on different data".into(),
            });
        }
        let map = &first.model().output_map;
        let spans: State = std::array::from_fn(|c| map.xmax[c] - map.xmin[c]);
        let mut offsets = vec![0];
        for m in &members {
            offsets.push(offsets.last().copied().unwrap_or(0) + m.state_len());
        }
        Ok(Ensemble { members, domain, spans, offsets })
    }

    pub fn members(&self) -> &[Surrogate] {
        &self.members
    }

    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// The training span of each state [m, m/s, rad, rad/s]: an uncertainty of 1 is a spread
    /// (standard deviation) of the members as wide as the data.
    pub fn spans(&self) -> &State {
        &self.spans
    }

    /// `f64`s per episode state (the members' together).
    pub fn state_len(&self) -> usize {
        self.offsets[self.members.len()]
    }

    /// Past samples a recorded start needs: the largest member's.
    pub fn history_len(&self) -> usize {
        self.members.iter().map(Surrogate::history_len).max().unwrap_or(1)
    }

    /// Every member's domain must hold the starting box ([`Surrogate::check_start_box`]).
    pub fn check_start_box(&self) -> Result<(), SurrogateError> {
        self.members.iter().try_for_each(Surrogate::check_start_box)
    }

    pub fn scratch(&self) -> EnsembleScratch {
        EnsembleScratch {
            members: self.members.iter().map(Surrogate::scratch).collect(),
            predictions: vec![[0.0; STATE]; self.members.len()],
        }
    }

    /// Every member started as [`Surrogate::start`]; checked against the common domain first,
    /// so a rejected start leaves `state` as it was.
    pub fn start(
        &self,
        observed: &State,
        dt: f64,
        past_voltage: impl Fn(&State) -> f64,
        state: &mut [f64],
    ) -> Result<(), SurrogateError> {
        self.check_whole(state);
        if let Some(exit) = self.domain.check_state(observed) {
            return Err(SurrogateError::StartOutside(exit));
        }
        // Into a copy: a member refusing after another has started must leave `state` whole.
        let mut next = state.to_vec();
        for (i, m) in self.members.iter().enumerate() {
            m.start(observed, dt, &past_voltage, &mut next[self.offsets[i]..self.offsets[i + 1]])?;
        }
        state.copy_from_slice(&next);
        Ok(())
    }

    /// Every member started from the last of `y` (`history_len()` states, oldest first) and `u`
    /// (`history_len() - 1` voltages [V]) it needs ([`Surrogate::start_from_history`]).
    pub fn start_from_history(&self, y: &[State], u: &[f64], state: &mut [f64]) -> Result<(), SurrogateError> {
        let n = self.history_len();
        check_history(n, y, u)?;
        self.check_whole(state);
        if let Some(exit) = y.last().and_then(|s| self.domain.check_state(s)) {
            return Err(SurrogateError::StartOutside(exit));
        }
        let mut next = state.to_vec();
        for (i, m) in self.members.iter().enumerate() {
            let h = m.history_len();
            m.start_from_history(&y[n - h..], &u[n - h..], &mut next[self.offsets[i]..self.offsets[i + 1]])?;
        }
        state.copy_from_slice(&next);
        Ok(())
    }

    fn check_whole(&self, state: &[f64]) {
        assert_eq!(state.len(), self.state_len(), "state buffer of state_len() values");
    }

    /// One step with `voltage` [V] held: every member predicts from its lines, the state moves
    /// on to their mean, and the returned uncertainty is the largest over the four states of the
    /// members' standard deviation divided by that state's training span ([`Self::spans`]).
    /// The voltage and the mean are checked against the common domain; on an exit `state` is
    /// unchanged.
    #[inline]
    pub fn advance(&self, state: &mut [f64], voltage: f64, scratch: &mut EnsembleScratch) -> Result<f64, DomainExit> {
        if let Some(exit) = self.domain.check_voltage(voltage) {
            return Err(exit);
        }
        let mut normalised = [0.0; STATE];
        for (i, m) in self.members.iter().enumerate() {
            let part = &state[self.offsets[i]..self.offsets[i + 1]];
            m.predict(part, voltage, &mut scratch.members[i], &mut scratch.predictions[i], &mut normalised);
        }
        let n = self.members.len() as f64;
        let mean: State = std::array::from_fn(|c| scratch.predictions.iter().map(|p| p[c]).sum::<f64>() / n);
        if let Some(exit) = self.domain.check_state(&mean) {
            return Err(exit);
        }
        let uncertainty = (0..STATE)
            .map(|c| {
                let var = scratch.predictions.iter().map(|p| (p[c] - mean[c]).powi(2)).sum::<f64>() / n;
                match (var.sqrt(), self.spans[c]) {
                    (sd, span) if span > 0.0 => sd / span,
                    (sd, _) => {
                        if sd > 0.0 {
                            f64::INFINITY
                        } else {
                            0.0
                        }
                    }
                }
            })
            .fold(0.0, f64::max);
        for (i, m) in self.members.iter().enumerate() {
            let part = &mut state[self.offsets[i]..self.offsets[i + 1]];
            m.shift(part, voltage, &mean, &m.normalise_state(&mean));
        }
        Ok(uncertainty)
    }
}
