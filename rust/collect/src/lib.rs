//! # servo-collect
//!
//! Closed-loop identification data, as in the paper: the plant stabilised by an LSVF, with
//! band-limited white noise added to the controller's voltage, `V = sat(-K s + w)`.
//!
//! Alignment: `u[k]` is the voltage held over the k-th sample period, which starts at state
//! `y[k]`; so `y[k+1]` follows from `y[k]` and `u[k]` (within an episode).
//! An episode whose state leaves the limits is cut at the last in-limit sample and reported in
//! [`Collected::falls`]; nothing past a fall is kept.

use servo_control::Gain;
use servo_env::{EnvConfig, EnvCore, EnvError, Reward};
use servo_excitation::BandLimitedNoise;
use servo_plant::{Plant, State};

/// What to collect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollectConfig {
    /// Length of each episode [s].
    pub duration_s: f64,
    /// Sample period [s].
    pub dt: f64,
    /// RK4 steps per sample period.
    pub substeps: u32,
    /// Standard deviation of the excitation noise [V].
    pub noise_std: f64,
    /// Sample periods each noise value is held for.
    pub noise_hold_steps: u32,
    /// LSVF gain [V/m, V s/m, V/rad, V s/rad].
    pub gain: Gain,
    /// Amplifier limit [V] (may be infinite).
    pub max_voltage: f64,
    /// A fall: `|x|` beyond this [m].
    pub x_limit: f64,
    /// A fall: `|theta|` beyond this [rad].
    pub theta_limit: f64,
    /// Number of episodes, each from `initial_state`.
    pub episodes: u32,
    /// Initial state of every episode.
    pub initial_state: State,
    pub seed: u64,
}

/// Which limit an episode crossed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FallReason {
    Position,
    Angle,
}

/// An episode that left the limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fall {
    pub episode: u32,
    /// Samples kept from that episode.
    pub samples_kept: usize,
    /// Time into the episode at which the limit was found crossed [s].
    pub time: f64,
    pub reason: FallReason,
    /// The out-of-limit state (not kept in the data).
    pub state: State,
}

/// The collected samples, episodes concatenated.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Collected {
    /// Applied voltage per sample [V].
    pub u: Vec<f64>,
    /// State per sample.
    pub y: Vec<State>,
    /// Time since the episode's start [s].
    pub t: Vec<f64>,
    /// Episode index per sample.
    pub episode: Vec<u32>,
    pub falls: Vec<Fall>,
}

/// Samples per episode for a duration [s] and sample period [s].
pub fn samples_per_episode(duration_s: f64, dt: f64) -> usize {
    (duration_s / dt + 1e-9).floor() as usize
}

/// Seed of episode `e` of a run seeded `seed`: splitmix64 decorrelates neighbouring seeds.
pub fn episode_seed(seed: u64, episode: u32) -> u64 {
    let mut z = seed.wrapping_add((episode as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Run the collection.
pub fn collect(plant: Plant, config: &CollectConfig) -> Result<Collected, EnvError> {
    if !(config.duration_s.is_finite() && config.duration_s > 0.0) {
        return Err(EnvError::InvalidConfig(format!("duration_s must be positive, got {}", config.duration_s)));
    }
    if !(config.noise_std.is_finite() && config.noise_std >= 0.0) {
        return Err(EnvError::InvalidConfig(format!("noise_std (V) must be non-negative, got {}", config.noise_std)));
    }
    if config.episodes == 0 {
        return Err(EnvError::InvalidConfig("episodes must be at least 1".into()));
    }
    let env_config = EnvConfig {
        dt: config.dt,
        substeps: config.substeps,
        max_voltage: config.max_voltage,
        x_limit: config.x_limit,
        theta_limit: config.theta_limit,
        controller: Some(config.gain),
        reward: Reward::Alive,
    };
    let mut env = EnvCore::new(plant, env_config)?;
    let n = samples_per_episode(config.duration_s, config.dt);
    let total = n * config.episodes as usize;
    let mut out = Collected {
        u: Vec::with_capacity(total),
        y: Vec::with_capacity(total),
        t: Vec::with_capacity(total),
        episode: Vec::with_capacity(total),
        falls: Vec::new(),
    };
    for e in 0..config.episodes {
        env.reset(config.initial_state)?;
        let mut noise = BandLimitedNoise::new(config.noise_std, config.noise_hold_steps, episode_seed(config.seed, e));
        for k in 0..n {
            let s = env.state();
            let t = env.time();
            let step = env.step(noise.next_value())?;
            out.u.push(step.voltage);
            out.y.push(s);
            out.t.push(t);
            out.episode.push(e);
            if step.terminated {
                let [x, ..] = step.state;
                let reason = if x.abs() > config.x_limit { FallReason::Position } else { FallReason::Angle };
                out.falls.push(Fall { episode: e, samples_kept: k + 1, time: step.time, reason, state: step.state });
                break;
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use servo_plant::Params;

    fn config() -> CollectConfig {
        CollectConfig {
            duration_s: 5.0,
            dt: 0.01,
            substeps: 2,
            noise_std: 5.0,
            noise_hold_steps: 1,
            gain: [-103.08, -249.34, -407.29, -74.33],
            max_voltage: 24.0,
            x_limit: 0.5,
            theta_limit: 0.21,
            episodes: 2,
            initial_state: [0.0; 4],
            seed: 3,
        }
    }

    #[test]
    fn samples_are_aligned_with_the_plant() {
        let plant = Plant::new(Params::PAPER).unwrap();
        let data = collect(plant, &config()).unwrap();
        assert_eq!(data.u.len(), 1000);
        assert!(data.falls.is_empty());
        for k in 0..499 {
            let next = plant.step(&data.y[k], data.u[k], 0.01, 2);
            assert_eq!(next, data.y[k + 1], "sample {k}");
        }
        assert_eq!(data.y[500], [0.0; 4], "second episode restarts");
        assert_eq!(&data.episode[498..502], &[0, 0, 1, 1]);
        assert!((data.t[499] - 4.99).abs() < 1e-9 && data.t[500] == 0.0);
        assert_ne!(data.u[1..500], data.u[501..1000], "episodes get different noise");
    }

    #[test]
    fn falls_are_cut_and_reported() {
        let plant = Plant::new(Params::PAPER).unwrap();
        let cfg = CollectConfig { noise_std: 40.0, noise_hold_steps: 10, ..config() };
        let data = collect(plant, &cfg).unwrap();
        assert!(!data.falls.is_empty(), "40 V held noise at +-24 V should topple the pendulum");
        let kept: usize =
            (0..cfg.episodes).map(|e| data.falls.iter().find(|f| f.episode == e).map_or(500, |f| f.samples_kept)).sum();
        assert_eq!(kept, data.u.len());
        for s in &data.y {
            assert!(s[0].abs() <= 0.5 && s[2].abs() <= 0.21);
        }
    }

    #[test]
    fn seeds_repeat_and_differ() {
        let plant = Plant::new(Params::PAPER).unwrap();
        let a = collect(plant, &config()).unwrap();
        let b = collect(plant, &config()).unwrap();
        assert_eq!(a, b);
        let c = collect(plant, &CollectConfig { seed: 4, ..config() }).unwrap();
        assert_ne!(a.u, c.u);
    }
}
