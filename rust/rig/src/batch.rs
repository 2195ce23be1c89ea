//! [`RigBatch`]: one rig around many plants (the sub-envs of a vector env), their episodes as
//! flat arrays, the encoders and the estimator in SIMD lanes.
//!
//! Sub-env `i` is, sample for sample, a [`RigState`](crate::RigState) given the same resets, bit
//! for bit: the readings are [`Sensing::read_lanes`], the estimates [`Filter::update_lanes`] and
//! the amplifier [`Actuation::amplify`], each the one definition the single rig runs too. Only
//! the layout differs: the delay lines share one ring head (every sub-env sends a command at
//! every sample), and nothing is stored per sub-env that all of them share.

use crate::sensing::{gaussian_pair, MAX_LANES};
use crate::{Actuation, Filter, RigConfig, RigError};
use servo_plant::State;
use servo_simd::{dispatch, Kernel, Lanes, Simd};

/// The episodes of `n` sub-envs on one rig.
#[derive(Debug, Clone, PartialEq)]
pub struct RigBatch {
    config: RigConfig,
    /// The estimator's coefficients (its registers are per sub-env, in `registers`).
    filter: Filter,
    whole: usize,
    fraction: f64,
    /// `whole + 2`: commands kept per sub-env.
    ring: usize,
    /// Where the newest command of every sub-env is in its row of `delay`.
    head: usize,
    /// Per sub-env the estimator's registers `[x z0, x z1, theta z0, theta z1]`.
    registers: Vec<[f64; 4]>,
    /// Per sub-env `ring` commands [V], row `i` at `i * ring`.
    delay: Vec<f64>,
    noise_seeds: Vec<u64>,
    samples: Vec<u64>,
    observations: Vec<State>,
}

impl RigBatch {
    /// `n` sub-envs on rig `config` at sample period `dt` [s] (checked by
    /// [`RigConfig::validate`]); each needs a [`RigBatch::reset`] before its first sample.
    pub fn new(config: RigConfig, dt: f64, n: usize) -> Result<Self, RigError> {
        config.validate(dt)?;
        let whole = config.actuation.delay_samples.floor() as usize;
        let ring = whole + 2;
        Ok(RigBatch {
            config,
            filter: config.estimator.filter(dt),
            whole,
            fraction: config.actuation.delay_samples - whole as f64,
            ring,
            head: 0,
            registers: vec![[0.0; 4]; n],
            delay: vec![0.0; n * ring],
            noise_seeds: vec![0; n],
            samples: vec![0; n],
            observations: vec![[0.0; 4]; n],
        })
    }

    pub fn len(&self) -> usize {
        self.observations.len()
    }

    pub fn is_empty(&self) -> bool {
        self.observations.is_empty()
    }

    pub fn config(&self) -> &RigConfig {
        &self.config
    }

    /// Every sub-env's last observation `[x, x_dot_hat, theta, theta_dot_hat]`.
    pub fn observations(&self) -> &[State] {
        &self.observations
    }

    /// All sub-envs, to reset some of them (the delay lines stay where they are).
    pub fn run(&mut self) -> RigRun<'_> {
        let head = self.head;
        self.run_at(head)
    }

    /// All sub-envs at their next sample: every delay line moves on one command, so the
    /// run's [`RigRun::actuate`] is this sample's (call it once per sample).
    pub fn next_sample(&mut self) -> RigRun<'_> {
        self.head = if self.head + 1 == self.ring { 0 } else { self.head + 1 };
        let head = self.head;
        self.run_at(head)
    }

    fn run_at(&mut self, head: usize) -> RigRun<'_> {
        RigRun {
            config: &self.config,
            filter: &self.filter,
            whole: self.whole,
            fraction: self.fraction,
            ring: self.ring,
            head,
            registers: &mut self.registers,
            delay: &mut self.delay,
            noise_seeds: &mut self.noise_seeds,
            samples: &mut self.samples,
            observations: &mut self.observations,
        }
    }

    /// Sub-env `i`'s episode as numbers, in [`RigState::snapshot`](crate::RigState::snapshot)'s
    /// layout: the registers, the commands oldest to newest, the noise seed and sample count
    /// (as their bits), the last observation.
    pub fn snapshot(&self, i: usize) -> Vec<f64> {
        let mut out = self.registers[i].to_vec();
        let row = &self.delay[i * self.ring..(i + 1) * self.ring];
        out.extend((1..=self.ring).map(|k| row[(self.head + k) % self.ring]));
        out.push(f64::from_bits(self.noise_seeds[i]));
        out.push(f64::from_bits(self.samples[i]));
        out.extend(self.observations[i]);
        out
    }

    /// Restore sub-env `i` from [`RigBatch::snapshot`]'s numbers (or a `RigState`'s of the same
    /// rig); a wrong length or a non-finite value is refused and changes nothing.
    pub fn restore(&mut self, i: usize, values: &[f64]) -> Result<(), RigError> {
        let expected = 4 + self.ring + 6;
        if values.len() != expected {
            return Err(RigError::SnapshotLength { expected, got: values.len() });
        }
        let (registers, rest) = values.split_at(4);
        let (commands, rest) = rest.split_at(self.ring);
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(finite(registers) && finite(commands) && finite(&rest[2..])) {
            return Err(RigError::SnapshotNotFinite);
        }
        self.registers[i].copy_from_slice(registers);
        let row = &mut self.delay[i * self.ring..(i + 1) * self.ring];
        for (k, &u) in (1..=self.ring).zip(commands) {
            row[(self.head + k) % self.ring] = u;
        }
        self.noise_seeds[i] = rest[0].to_bits();
        self.samples[i] = rest[1].to_bits();
        self.observations[i] = [rest[2], rest[3], rest[4], rest[5]];
        Ok(())
    }
}

/// A run of consecutive sub-envs of a [`RigBatch`] at one sample (a step split across threads
/// splits it with [`RigRun::split_at`]); index `i` is the run's own.
pub struct RigRun<'a> {
    config: &'a RigConfig,
    filter: &'a Filter,
    whole: usize,
    fraction: f64,
    ring: usize,
    head: usize,
    registers: &'a mut [[f64; 4]],
    delay: &'a mut [f64],
    noise_seeds: &'a mut [u64],
    samples: &'a mut [u64],
    observations: &'a mut [State],
}

impl<'a> RigRun<'a> {
    pub fn len(&self) -> usize {
        self.observations.len()
    }

    pub fn is_empty(&self) -> bool {
        self.observations.is_empty()
    }

    /// The first `k` sub-envs and the rest.
    pub fn split_at(self, k: usize) -> (RigRun<'a>, RigRun<'a>) {
        let (registers, registers2) = self.registers.split_at_mut(k);
        let (delay, delay2) = self.delay.split_at_mut(k * self.ring);
        let (noise_seeds, noise_seeds2) = self.noise_seeds.split_at_mut(k);
        let (samples, samples2) = self.samples.split_at_mut(k);
        let (observations, observations2) = self.observations.split_at_mut(k);
        let (config, filter, whole, fraction, ring, head) =
            (self.config, self.filter, self.whole, self.fraction, self.ring, self.head);
        (
            RigRun {
                config,
                filter,
                whole,
                fraction,
                ring,
                head,
                registers,
                delay,
                noise_seeds,
                samples,
                observations,
            },
            RigRun {
                config,
                filter,
                whole,
                fraction,
                ring,
                head,
                registers: registers2,
                delay: delay2,
                noise_seeds: noise_seeds2,
                samples: samples2,
                observations: observations2,
            },
        )
    }

    /// Sub-env `i`'s last observation.
    #[inline]
    pub fn observation(&self, i: usize) -> State {
        self.observations[i]
    }

    /// [`RigState::reset`](crate::RigState::reset) of sub-env `i`: the amplifier at 0 V, the
    /// encoders read at true state `state`, the filters at rest there, noise seeded
    /// `noise_seed`; returns the first observation.
    pub fn reset(&mut self, i: usize, state: &State, noise_seed: u64) -> State {
        self.delay[i * self.ring..(i + 1) * self.ring].fill(0.0);
        self.noise_seeds[i] = noise_seed;
        self.samples[i] = 1;
        let [x, theta] = self.config.sensing.read(state, noise_seed, 0);
        let (mut fx, mut ft) = (*self.filter, *self.filter);
        fx.rest_at(x);
        ft.rest_at(theta);
        self.registers[i] = [fx.z[0], fx.z[1], ft.z[0], ft.z[1]];
        self.observations[i] = [x, 0.0, theta, 0.0];
        self.observations[i]
    }

    /// [`RigState::actuate`](crate::RigState::actuate) of every sub-env: send `commanded[i]`
    /// [V]; the plant receives `first[i]` [V] over the leading returned fraction of the period
    /// (the same for all: one rig), then `second[i]` [V].
    #[inline]
    pub fn actuate(&mut self, commanded: &[f64], first: &mut [f64], second: &mut [f64]) -> f64 {
        let (n, ring, head) = (self.len(), self.ring, self.head);
        let at = |ago: usize| if head >= ago { head - ago } else { head + ring - ago };
        let (newest, older) = (at(self.whole), at(self.whole + 1));
        let a: &Actuation = &self.config.actuation;
        let (commanded, first, second) = (&commanded[..n], &mut first[..n], &mut second[..n]);
        for (i, row) in self.delay.chunks_exact_mut(ring).enumerate() {
            row[head] = commanded[i];
            (first[i], second[i]) = (a.amplify(row[older]), a.amplify(row[newest]));
        }
        self.fraction
    }

    /// [`RigState::measure`](crate::RigState::measure) of every sub-env: read the encoders at
    /// true state `states[i]`, update the estimator; the observations after it are
    /// [`RigRun::observation`]'s. With the widest SIMD the CPU has, bit for bit the single rig.
    pub fn measure(&mut self, states: &[State]) {
        assert_eq!(states.len(), self.len(), "one true state per sub-env");
        let kernel = Measure {
            config: self.config,
            filter: self.filter,
            states,
            noise_seeds: self.noise_seeds,
            samples: self.samples,
            registers: self.registers,
            observations: self.observations,
        };
        dispatch(Simd::detect(), kernel);
    }
}

struct Measure<'r> {
    config: &'r RigConfig,
    filter: &'r Filter,
    states: &'r [State],
    noise_seeds: &'r [u64],
    samples: &'r mut [u64],
    registers: &'r mut [[f64; 4]],
    observations: &'r mut [State],
}

impl Kernel for Measure<'_> {
    type Output = ();

    /// Groups of `L::LANES` sub-envs, then the rest one by one.
    #[inline(always)]
    fn run<L: Lanes>(self) {
        let Measure { config, filter, states, noise_seeds, samples, registers, observations } = self;
        let n = L::LANES;
        let done = states.len() / n * n;
        for start in (0..done).step_by(n) {
            let r = start..start + n;
            measure_lanes::<L>(
                config,
                filter,
                &states[r.clone()],
                &noise_seeds[r.clone()],
                &mut samples[r.clone()],
                &mut registers[r.clone()],
                &mut observations[r],
            );
        }
        for i in done..states.len() {
            let r = i..i + 1;
            measure_lanes::<f64>(
                config,
                filter,
                &states[r.clone()],
                &noise_seeds[r.clone()],
                &mut samples[r.clone()],
                &mut registers[r.clone()],
                &mut observations[r],
            );
        }
    }
}

/// One sample of `L::LANES` sub-envs' encoders and estimators (`RigState::measure` lane by lane).
#[inline(always)]
fn measure_lanes<L: Lanes>(
    config: &RigConfig,
    filter: &Filter,
    states: &[State],
    seeds: &[u64],
    samples: &mut [u64],
    registers: &mut [[f64; 4]],
    observations: &mut [State],
) {
    let [x, theta] = config.sensing.read_lanes(L::from_fn(|i| states[i][0]), L::from_fn(|i| states[i][2]), |i| {
        gaussian_pair(seeds[i], samples[i])
    });
    for k in samples.iter_mut() {
        *k += 1;
    }
    let mut zx = [L::from_fn(|i| registers[i][0]), L::from_fn(|i| registers[i][1])];
    let mut zt = [L::from_fn(|i| registers[i][2]), L::from_fn(|i| registers[i][3])];
    let (vx, vt) = (filter.update_lanes(&mut zx, x), filter.update_lanes(&mut zt, theta));
    let mut out = [[0.0; MAX_LANES]; 8];
    for (v, o) in [x, vx, theta, vt, zx[0], zx[1], zt[0], zt[1]].into_iter().zip(out.iter_mut()) {
        v.write(o);
    }
    for i in 0..L::LANES {
        observations[i] = [out[0][i], out[1][i], out[2][i], out[3][i]];
        registers[i] = [out[4][i], out[5][i], out[6][i], out[7][i]];
    }
}
