//! A batch on a rig against single `EnvCore::with_rig` envs: sub-env for sub-env, bit for bit,
//! across autoresets, threads, randomisation, given starts and snapshots.

mod common;

use common::Out;
use servo_env::start::draw_start;
use servo_env::{EnvConfig, EnvCore, Reward};
use servo_plant::{preset, Friction, Params, Plant, State};
use servo_rig::{Actuation, RigConfig, Sensing};
use servo_vector::numpy_rng::Pcg64;
use servo_vector::{
    consecutive_seeds, Autoreset, Batch, BatchOptions, Randomization, Reset, SnapshotArrays, Spread, TruePlant,
    VecError,
};

const K: [f64; 4] = [-30.0, -35.0, -110.0, -15.0];

/// The IP02-like rig with a fractional delay (1.3 samples), a deadband and encoder noise: every
/// part of the rig that can differ between a batch and the single env is on.
fn noisy_rig() -> RigConfig {
    RigConfig {
        sensing: Sensing { x_noise_std: 2e-5, theta_noise_std: 1e-3, ..RigConfig::IP02.sensing },
        actuation: Actuation { delay_samples: 1.3, deadband: 0.05, voltage_offset: 0.0 },
        ..RigConfig::IP02
    }
}

fn ip02(i: usize) -> Plant {
    let mut p = preset("quanser-ip02").unwrap().params;
    p.set("Bm", p.motor_friction * (1.0 + 0.02 * i as f64)).unwrap();
    Plant::new(p).unwrap()
}

/// Per sub-env: its own parameters, the LSVF on every other one, the quadratic reward on every third;
/// four RK4 substeps, so 1.3 samples of delay split them 2 + 3.
fn setup(n: usize) -> (Vec<Plant>, Vec<EnvConfig>) {
    let plants = (0..n).map(ip02).collect();
    let configs = (0..n)
        .map(|i| EnvConfig {
            substeps: 4,
            controller: (i % 2 == 0).then_some(K),
            reward: if i % 3 == 0 { Reward::Quadratic } else { Reward::Alive },
            ..EnvConfig::default()
        })
        .collect();
    (plants, configs)
}

fn f32s(s: &State) -> [f32; 4] {
    [s[0] as f32, s[1] as f32, s[2] as f32, s[3] as f32]
}

/// What `gym.make("ServoPendulum-v0", rig=..., portable_trig=True)` in a `TimeLimit` does, with
/// Gymnasium's next-step or same-step autoreset around it: `EnvCore::with_rig` reset from NumPy's
/// stream of its seed (`reset_random`: the start, then the noise seed).
struct Single {
    core: EnvCore,
    config: EnvConfig,
    rig: RigConfig,
    rng: Pcg64,
    steps: u64,
    done: bool,
}

/// One step of a single env: (obs, reward, terminated, truncated, voltage, time, final obs).
type Step = ([f32; 4], f64, bool, bool, f64, f64, Option<[f32; 4]>);

impl Single {
    fn new(plant: Plant, config: EnvConfig, rig: RigConfig, seed: u64) -> Self {
        let core = EnvCore::with_rig(plant.with_portable_trig(true), config, rig).unwrap();
        let mut s = Single { core, config, rig, rng: Pcg64::from_seed(seed), steps: 0, done: false };
        s.reset(None);
        s
    }

    /// A random start; with `params`, on a plant of those parameters (randomisation's draw).
    fn reset(&mut self, params: Option<Params>) -> State {
        if let Some(p) = params {
            let plant = Plant::new(p).unwrap().with_portable_trig(true);
            self.core = EnvCore::with_rig(plant, self.config, self.rig).unwrap();
        }
        self.core.reset_random(&mut self.rng).unwrap();
        (self.steps, self.done) = (0, false);
        self.core.observation()
    }

    fn step(&mut self, action: f64, limit: u64, mode: Autoreset, params: Option<Params>) -> Step {
        if self.done {
            assert_eq!(mode, Autoreset::NextStep);
            let o = self.reset(params);
            return (f32s(&o), 0.0, false, false, 0.0, 0.0, None);
        }
        let t = self.core.step(action).unwrap();
        self.steps += 1;
        let truncated = self.steps >= limit;
        self.done = t.terminated || truncated;
        if self.done && mode == Autoreset::SameStep {
            let o = self.reset(params);
            return (f32s(&o), t.reward, t.terminated, truncated, 0.0, 0.0, Some(f32s(&t.observation)));
        }
        (f32s(&t.observation), t.reward, t.terminated, truncated, t.voltage, t.time, None)
    }
}

fn seeded_reset(batch: &mut Batch, seed: u64) -> Vec<f32> {
    let mut obs = vec![0.0; 4 * batch.len()];
    let seeds = consecutive_seeds(seed, batch.len()).unwrap();
    batch.reset(&Reset { seeds: Some(&seeds), ..Reset::default() }, &mut obs).unwrap();
    obs
}

fn actions(n: usize, k: usize) -> Vec<f64> {
    (0..n).map(|i| 5.0 * ((k * (i + 2)) as f64 * 0.31).sin()).collect()
}

/// Steps `batch` and `singles` side by side and checks every output of every sub-env; returns
/// (terminations, truncations).
fn run_side_by_side(
    batch: &mut Batch,
    singles: &mut [Single],
    steps: usize,
    limit: u64,
    randomized: bool,
) -> (usize, usize) {
    let n = batch.len();
    let mode = batch.autoreset();
    let mut out = Out::new(n);
    let (mut ends, mut truncations) = (0, 0);
    for k in 0..steps {
        let a = actions(n, k);
        batch.step(&a, out.view()).unwrap();
        for (i, s) in singles.iter_mut().enumerate() {
            let params = randomized.then(|| batch.params(i).unwrap());
            let (obs, r, term, trunc, v, t, fin) = s.step(a[i], limit, mode, params);
            assert_eq!(out.obs(i), obs, "observation, sub-env {i}, step {k}");
            assert_eq!((out.reward[i], out.terminated[i], out.truncated[i]), (r, term, trunc), "sub-env {i} step {k}");
            assert_eq!((out.voltage[i], out.time[i]), (v, t), "voltage and time, sub-env {i} step {k}");
            assert_eq!(batch.state(i), s.core.state(), "the true state, sub-env {i} step {k}");
            if let Some(f) = fin {
                assert_eq!(out.final_obs[4 * i..4 * i + 4], f, "final observation, sub-env {i} step {k}");
            }
            ends += term as usize;
            truncations += trunc as usize;
        }
    }
    (ends, truncations)
}

#[test]
fn each_sub_env_is_the_single_env_on_the_rig_across_autoresets_and_threads() {
    // 21: SIMD groups of 8 or 4 and a remainder; with two threads, chunks of 16 and 5.
    let n = 21;
    let limit = 120;
    let rig = noisy_rig();
    for (mode, threads) in [(Autoreset::NextStep, 1), (Autoreset::SameStep, 1), (Autoreset::NextStep, 2)] {
        let (plants, configs) = setup(n);
        let options =
            BatchOptions { max_episode_steps: Some(limit), autoreset: mode, threads, ..BatchOptions::default() };
        let mut batch = Batch::new(TruePlant, plants.clone(), configs.clone(), options).unwrap().with_rig(rig).unwrap();
        batch.set_parallel_min(1);
        assert_eq!(batch.rig(), Some(&rig));
        let obs0 = seeded_reset(&mut batch, 40);
        let mut singles: Vec<Single> = (0..n).map(|i| Single::new(plants[i], configs[i], rig, 40 + i as u64)).collect();
        for (i, s) in singles.iter().enumerate() {
            assert_eq!(obs0[4 * i..4 * i + 4], f32s(&s.core.observation()), "first observation, sub-env {i}");
            assert_eq!(batch.state(i), s.core.state());
            assert_eq!(batch.rig_snapshot(i), s.core.rig().map(|r| r.snapshot()));
        }
        let (ends, truncations) = run_side_by_side(&mut batch, &mut singles, 400, limit, false);
        assert!(ends > 10 && truncations > 10, "both episode ends are covered: {ends} {truncations} ({mode:?})");
    }
}

#[test]
fn randomised_parameters_keep_the_rig_friction_and_match_single_envs_on_the_drawn_plant() {
    let n = 9;
    let rig = noisy_rig();
    let r = Randomization::new().with("Ra", Spread::Relative(0.2)).unwrap().with("M", Spread::Relative(0.1)).unwrap();
    let (plants, configs) = setup(n);
    let options = BatchOptions { max_episode_steps: Some(100), randomization: r, ..BatchOptions::default() };
    let mut batch = Batch::new(TruePlant, plants, configs.clone(), options).unwrap().with_rig(rig).unwrap();
    seeded_reset(&mut batch, 3);
    assert_eq!(batch.model(0).friction(), &rig.friction, "a drawn plant keeps the rig's dry friction");
    let mut singles: Vec<Single> = (0..n)
        .map(|i| Single::new(Plant::new(batch.params(i).unwrap()).unwrap(), configs[i], rig, 3 + i as u64))
        .collect();
    let (ends, truncations) = run_side_by_side(&mut batch, &mut singles, 300, 100, true);
    assert!(ends + truncations > 9, "autoresets redraw: {ends} {truncations}");
}

#[test]
fn a_given_start_seeds_the_noise_as_the_single_env_does() {
    let n = 5;
    let rig = noisy_rig();
    let (plants, configs) = setup(n);
    let options = BatchOptions { max_episode_steps: None, ..BatchOptions::default() };
    let mut batch = Batch::new(TruePlant, plants.clone(), configs.clone(), options).unwrap().with_rig(rig).unwrap();
    let starts: Vec<State> = (0..n).map(|i| [0.01 * i as f64, 0.0, 0.02, -0.1]).collect();
    let seeds = consecutive_seeds(100, n).unwrap();
    let mut obs = vec![0.0; 4 * n];
    batch.reset(&Reset { seeds: Some(&seeds), states: Some(&starts), ..Reset::default() }, &mut obs).unwrap();
    let mut out = Out::new(n);
    let mut singles: Vec<(EnvCore, Pcg64)> = (0..n)
        .map(|i| {
            let mut core = EnvCore::with_rig(plants[i].with_portable_trig(true), configs[i], rig).unwrap();
            let mut rng = Pcg64::from_seed(100 + i as u64);
            // ServoPendulum-v0's `np_random.integers(2**63)`.
            core.reset_seeded(starts[i], rng.next_u64() >> 1).unwrap();
            assert_eq!(obs[4 * i..4 * i + 4], f32s(&core.observation()));
            (core, rng)
        })
        .collect();
    for k in 0..60 {
        let a = actions(n, k);
        batch.step(&a, out.view()).unwrap();
        for (i, (core, _)) in singles.iter_mut().enumerate() {
            let t = core.step(a[i]).unwrap();
            assert_eq!(out.obs(i), f32s(&t.observation), "sub-env {i} step {k}");
        }
    }
    // And the start stream continues where the single env's does: the next drawn start agrees.
    batch.reset(&Reset::default(), &mut obs).unwrap();
    for (i, (_, rng)) in singles.iter_mut().enumerate() {
        assert_eq!(batch.state(i), draw_start(rng));
    }
}

#[test]
fn an_ideal_rig_moves_the_true_states_as_no_rig() {
    // No delay, no deadband, no friction: the plant receives the command, so the truth is the
    // plain batch's bit for bit (without the LSVF, which would act on the estimate); only the
    // observation differs. No episode ends: a rig's reset draws its noise seed from the start
    // stream, so later starts differ from the plain batch's.
    let n = 12;
    let ideal = RigConfig { actuation: Actuation::IDEAL, friction: Friction::NONE, ..RigConfig::IP02 };
    let config = EnvConfig { x_limit: f64::INFINITY, theta_limit: f64::INFINITY, ..EnvConfig::default() };
    let params = vec![preset("quanser-ip02").unwrap().params; n];
    let options = || BatchOptions { max_episode_steps: None, ..BatchOptions::default() };
    let mut plain = Batch::plant(&params, config, options()).unwrap();
    let mut rigged = Batch::plant(&params, config, options()).unwrap().with_rig(ideal).unwrap();
    let (o1, o2) = (seeded_reset(&mut plain, 5), seeded_reset(&mut rigged, 5));
    assert_ne!(o1, o2, "the rig's first observation has zero velocity estimates");
    let (mut a, mut b) = (Out::new(n), Out::new(n));
    let mut differs = false;
    for k in 0..300 {
        let act = actions(n, k);
        plain.step(&act, a.view()).unwrap();
        rigged.step(&act, b.view()).unwrap();
        assert_eq!(plain.states(), rigged.states(), "step {k}");
        assert_eq!((&a.reward, &a.terminated, &a.voltage), (&b.reward, &b.terminated, &b.voltage));
        differs |= a.obs != b.obs;
    }
    assert!(differs, "the observation is the rig's");
}

#[test]
fn snapshots_carry_the_rig_episodes() {
    let n = 6;
    let rig = noisy_rig();
    let build = || {
        let (plants, configs) = setup(n);
        Batch::new(TruePlant, plants, configs, BatchOptions::default()).unwrap().with_rig(rig).unwrap()
    };
    let mut a = build();
    seeded_reset(&mut a, 8);
    let mut out = Out::new(n);
    for k in 0..45 {
        a.step(&actions(n, k), out.view()).unwrap();
    }
    let snap = a.snapshot();
    assert_eq!(snap.rigs.len(), n);
    let arrays = SnapshotArrays::from_snapshot(snap.clone());
    assert!(arrays.rigs.is_some());
    let mut b = build();
    b.restore(&arrays.into_snapshot(n).unwrap()).unwrap();
    let mut out_b = Out::new(n);
    for k in 45..300 {
        a.step(&actions(n, k), out.view()).unwrap();
        b.step(&actions(n, k), out_b.view()).unwrap();
        assert_eq!((&out.obs, &out.reward), (&out_b.obs, &out_b.reward), "step {k}");
    }
    assert_eq!(a.snapshot(), b.snapshot());
    // A rig episode of the wrong length is refused and changes nothing; so are rig episodes for a
    // batch without a rig.
    let before = b.snapshot();
    let mut short = snap.clone();
    short.rigs[2].pop();
    let e = b.restore(&short).unwrap_err();
    assert!(matches!(e, VecError::Rig(_)) && e.field() == "rig_state", "{e}");
    assert_eq!(b.snapshot(), before);
    let mut plain = Batch::plant(&vec![Params::PAPER; n], EnvConfig::default(), BatchOptions::default()).unwrap();
    assert!(matches!(plain.restore(&snap), Err(VecError::Snapshot(_))));
    assert!(SnapshotArrays::from_snapshot(plain.snapshot()).rigs.is_none());
}

#[test]
fn a_bad_rig_names_its_field() {
    let params = vec![Params::PAPER; 3];
    let batch = || Batch::plant(&params, EnvConfig::default(), BatchOptions::default()).unwrap();
    let fast = RigConfig {
        estimator: servo_rig::Estimator { cutoff_hz: 80.0, ..RigConfig::IP02.estimator },
        ..RigConfig::IP02
    };
    let e = batch().with_rig(fast).err().unwrap();
    assert_eq!(e.field(), "estimator_cutoff_hz", "{e}");
    let sticky =
        RigConfig { friction: Friction { cart_stick_velocity: -1.0, ..RigConfig::IP02.friction }, ..RigConfig::IP02 };
    assert_eq!(batch().with_rig(sticky).err().unwrap().field(), "vc");
    // Friction this steep is a rate two RK4 substeps cannot follow: refused by name.
    let stiff =
        RigConfig { friction: Friction { cart_stick_velocity: 1e-7, ..RigConfig::IP02.friction }, ..RigConfig::IP02 };
    let e = batch().with_rig(stiff).err().unwrap();
    assert!(matches!(e, VecError::Config { index: 0, .. }) && e.field() == "substeps", "{e}");
}
