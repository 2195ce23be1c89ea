//! The surrogate env against the model's own free run, its domain, and bad models and inputs.

use nalgebra::DVector;
use servo_env::{EnvConfig, EnvError};
use servo_narx::{ClosedLoop, Lags, MapMinMax, NarxModel, Network, Signal};
use servo_surrogate::{DomainExit, Ensemble, Surrogate, SurrogateEnvCore, SurrogateError};
use std::sync::Arc;

/// A deterministic pseudo-random network (no training needed to test stepping).
fn model(lags: Lags, hidden: usize, linear: bool, increment: bool, n_outputs: usize) -> NarxModel {
    seeded(lags, hidden, linear, increment, n_outputs, 12345)
}

/// [`model`] with its weights drawn from `seed` (the members of an ensemble).
fn seeded(lags: Lags, hidden: usize, linear: bool, increment: bool, n_outputs: usize, seed: u64) -> NarxModel {
    let r = lags.n_regressors(1);
    let n = Network::n_params_for(r, hidden, n_outputs, linear);
    let mut seed = seed;
    let weights = DVector::from_fn(n, |_, _| {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.4
    });
    let range = [0.1, 0.15, 0.21, 1.2, 1.0];
    NarxModel {
        lags,
        n_inputs: 1,
        n_outputs,
        input_map: MapMinMax { xmin: vec![-24.0], xmax: vec![24.0] },
        output_map: MapMinMax {
            xmin: range[..n_outputs].iter().map(|v| -v).collect(),
            xmax: range[..n_outputs].to_vec(),
        },
        network: Network { n_in: r, hidden, n_out: n_outputs, linear, weights },
        increment,
    }
}

fn config(controller: Option<[f64; 4]>) -> EnvConfig {
    EnvConfig { controller, x_limit: f64::INFINITY, theta_limit: f64::INFINITY, ..EnvConfig::default() }
}

fn env(m: &NarxModel, margin: f64, controller: Option<[f64; 4]>) -> SurrogateEnvCore {
    SurrogateEnvCore::new(Arc::new(Surrogate::new(m.clone(), margin).unwrap()), config(controller)).unwrap()
}

fn voltages(t: usize) -> Vec<f64> {
    (0..t).map(|k| 3.0 * (0.37 * k as f64).sin() + 2.0 * (1.3 * k as f64).cos()).collect()
}

fn structures() -> Vec<NarxModel> {
    vec![
        model(Lags { input: 1, output: vec![1; 4] }, 10, true, false, 4),
        model(Lags { input: 1, output: vec![1; 4] }, 0, true, true, 4),
        model(Lags { input: 2, output: vec![2; 4] }, 6, false, false, 4),
        model(Lags { input: 3, output: vec![2, 1, 2, 0] }, 5, true, false, 4),
    ]
}

#[test]
fn an_open_loop_episode_is_the_models_free_run_bit_for_bit() {
    for m in structures() {
        let l = m.max_lag();
        let t = 200;
        let u = voltages(t);
        // Recorded history: the first L states, the L - 1 voltages between them.
        let y_init: Vec<[f64; 4]> = (0..l).map(|k| [0.01 * k as f64, -0.02, 0.03 + 0.001 * k as f64, 0.05]).collect();
        let mut y_init_signal = Signal::zeros(t, 4);
        for (k, row) in y_init.iter().enumerate() {
            y_init_signal.row_mut(k).copy_from_slice(row);
        }
        let expected = m.simulate(&Signal::new(u.clone(), 1), &y_init_signal);

        let mut e = env(&m, f64::INFINITY, None);
        e.reset_from_history(&y_init, &u[..l - 1]).unwrap();
        for k in l..t {
            let step = e.step(u[k - 1]).unwrap();
            assert!(step.out_of_domain.is_none());
            assert_eq!(step.state.as_slice(), expected.row(k - l), "lags {:?}, step {k}", m.lags);
        }
    }
}

#[test]
fn a_closed_loop_episode_is_the_models_closed_loop_free_run() {
    let k = [-103.08, -249.34, -407.29, -74.33];
    for m in structures() {
        let l = m.max_lag();
        let t = 300;
        let w = voltages(t);
        let y0 = [0.0, 0.0, 0.02, 0.0];
        let mut e = env(&m, f64::INFINITY, Some(k));
        e.reset(y0).unwrap();
        // The same start for the model's own routine: the lines the env filled, read back.
        let lines = e.delay_lines().to_vec();
        let depth = m.lags.output.iter().copied().max().unwrap_or(0);
        let mut y_init = Signal::zeros(l, 4);
        let mut u_init = Signal::zeros(l, 1);
        for d in 0..l {
            let row = l - 1 - d;
            for c in 0..4 {
                let v = if d < depth { lines[4 + 4 * d + c] } else { 0.0 };
                y_init.row_mut(row)[c] = m.output_map.reverse(c, v);
            }
        }
        for d in 1..m.lags.input {
            u_init.row_mut(l - 1 - d)[0] = m.input_map.reverse(0, lines[4 + 4 * depth + d - 1]);
        }
        // simulate_closed_loop takes u[L-1] from u_init; the env computes it from the LSVF.
        u_init.row_mut(l - 1)[0] = (w[l - 1] - k.iter().zip(&y0).map(|(a, b)| a * b).sum::<f64>()).clamp(-24.0, 24.0);
        let control = ClosedLoop { gain: k.to_vec(), max_input: 24.0 };
        let (expected, _) = m.simulate_closed_loop(&control, &Signal::new(w.clone(), 1), &y_init, &u_init, None);
        for j in l..t {
            let s = e.step(w[j - 1]).unwrap().state;
            for c in 0..4 {
                let want = expected.row(j - l)[c];
                assert!((s[c] - want).abs() <= 1e-9 * want.abs().max(1e-3), "lags {:?} step {j}: {s:?}", m.lags);
            }
        }
    }
}

#[test]
fn models_that_cannot_stand_in_for_the_pendulum_are_named() {
    let three = model(Lags { input: 1, output: vec![1; 3] }, 4, false, false, 3);
    let e = Surrogate::new(three, 0.1).unwrap_err();
    assert!(e.to_string().contains("1 input(s) and 3 output(s)") && e.field() == "n_outputs", "{e}");
    let deaf = model(Lags { input: 0, output: vec![1; 4] }, 4, false, false, 4);
    let e = Surrogate::new(deaf, 0.1).unwrap_err();
    assert!(e.to_string().contains("input lag is 0") && e.field() == "input_lags", "{e}");
    let mut broken = model(Lags { input: 1, output: vec![1; 4] }, 4, false, false, 4);
    broken.network.weights[0] = f64::NAN;
    let e = Surrogate::new(broken, 0.1).unwrap_err();
    assert!(e.to_string().contains("not all finite") && e.field() == "weights", "{e}");
    let ok = model(Lags { input: 1, output: vec![1; 4] }, 4, false, false, 4);
    let e = Surrogate::new(ok, -0.1).unwrap_err();
    assert!(e.to_string().contains("margin") && e.field() == "domain_margin", "{e}");
}

#[test]
fn leaving_the_domain_refuses_the_step_and_says_why() {
    // A model that drifts: x grows by 9.9 mm per step (increment, linear term only, bias only).
    let mut m = model(Lags { input: 1, output: vec![1; 4] }, 0, true, true, 4);
    m.network.weights.fill(0.0);
    let x_bias = 0.0099 * m.output_map.coefficients(0).0; // normalised units per step
    m.network.weights[0] = x_bias; // output 0's bias (hidden 0: the row starts with the bias)
    let mut e = env(&m, 0.1, None);
    e.reset([0.0; 4]).unwrap();
    // Domain of x: [-0.1, 0.1] widened by 10 % of the 0.2 m span: [-0.12, 0.12].
    let mut steps = 0;
    let last = loop {
        let t = e.step(0.0).unwrap();
        if t.out_of_domain.is_some() {
            break t;
        }
        steps += 1;
    };
    assert_eq!(steps, 12, "x reaches 0.1188 m after 12 steps and the 13th would leave");
    assert!((last.state[0] - 0.1188).abs() < 1e-12, "the state stays the last one inside: {:?}", last.state);
    assert!((last.time - 0.12).abs() < 1e-12 && last.reward == 0.0 && !last.terminated);
    let why = last.out_of_domain.unwrap();
    assert!(matches!(why, DomainExit::State { index: 0, .. }));
    assert!(why.to_string().contains("predicted x = 0.1287"), "{why}");
    assert_eq!(e.state(), last.state, "nothing moved");

    // A voltage beyond the training range (24 V + 10 % of 48 V = 28.8 V), allowed by the amplifier.
    let mut loud = SurrogateEnvCore::new(
        Arc::new(Surrogate::new(m.clone(), 0.1).unwrap()),
        EnvConfig { max_voltage: 48.0, ..config(None) },
    )
    .unwrap();
    loud.reset([0.0; 4]).unwrap();
    assert!(loud.step(28.0).unwrap().out_of_domain.is_none());
    let t = loud.step(30.0).unwrap();
    assert!(matches!(t.out_of_domain, Some(DomainExit::Voltage { .. })), "{t:?}");
    assert!(t.out_of_domain.unwrap().to_string().contains("30.000000 V"));
}

#[test]
fn a_prediction_that_overflows_is_caught() {
    let mut m = model(Lags { input: 1, output: vec![1; 4] }, 0, true, false, 4);
    m.network.weights.fill(0.0);
    m.network.weights[0] = 1e308; // output 0: bias + weight on the voltage overflow together
    m.network.weights[1] = 1e308;
    let mut e = env(&m, f64::INFINITY, None);
    e.reset([0.0; 4]).unwrap();
    let t = e.step(24.0).unwrap();
    assert!(matches!(t.out_of_domain, Some(DomainExit::NonFinite { index: 0, .. })), "{t:?}");
    assert!(t.out_of_domain.unwrap().to_string().contains("broke down"));
    assert_eq!(e.state(), [0.0; 4]);
}

#[test]
fn bad_starts_and_actions_leave_the_episode_unchanged() {
    let m = model(Lags { input: 2, output: vec![2; 4] }, 4, false, false, 4);
    let mut e = env(&m, 0.1, None);
    e.reset([0.01, 0.0, 0.02, 0.0]).unwrap();
    e.step(1.0).unwrap();
    let (lines, time) = (e.delay_lines().to_vec(), e.time());
    assert!(matches!(e.step(f64::NAN), Err(EnvError::NonFiniteAction(_))));
    assert!(matches!(e.reset([0.0, f64::NAN, 0.0, 0.0]), Err(SurrogateError::Env(EnvError::NonFiniteState(_)))));
    let outside = e.reset([0.3, 0.0, 0.0, 0.0]).unwrap_err();
    assert_eq!(outside.field(), "x");
    let outside = outside.to_string();
    assert!(outside.contains("outside the model's domain") && outside.contains("x = 0.3"), "{outside}");
    let short = e.reset_from_history(&[[0.0; 4]], &[]).unwrap_err().to_string();
    assert!(short.contains("last 2 state(s) and the 1 voltage(s)"), "{short}");
    assert!(e.restore(&[0.0; 3], 0.0, false).is_err());
    assert_eq!((e.delay_lines(), e.time()), (lines.as_slice(), time));
}

#[test]
fn a_start_fills_past_states_at_the_current_velocities() {
    let m = model(Lags { input: 2, output: vec![2; 4] }, 4, false, false, 4);
    let s = Surrogate::new(m.clone(), 0.1).unwrap();
    let mut state = vec![0.0; s.state_len()];
    assert_eq!(s.state_len(), 4 + 8 + 1);
    s.start(&[0.01, 0.1, 0.02, -0.5], 0.01, |_| 2.0, &mut state).unwrap();
    let back: Vec<f64> = (0..4).map(|c| m.output_map.reverse(c, state[8 + c])).collect();
    let want = [0.01 - 0.001, 0.1, 0.02 + 0.005, -0.5];
    for c in 0..4 {
        assert!((back[c] - want[c]).abs() < 1e-15, "{back:?}");
    }
    assert!((m.input_map.reverse(0, state[12]) - 2.0).abs() < 1e-15);
}

// Ensembles ------------------------------------------------------------------------------------

fn ensemble_env(members: &[NarxModel], limit: f64, controller: Option<[f64; 4]>) -> SurrogateEnvCore {
    let members = members.iter().map(|m| Surrogate::new(m.clone(), 0.5).unwrap()).collect();
    SurrogateEnvCore::with_ensemble(Arc::new(Ensemble::new(members).unwrap()), config(controller), limit).unwrap()
}

fn lags2() -> Lags {
    Lags { input: 2, output: vec![2; 4] }
}

#[test]
fn an_ensemble_steps_on_the_members_mean_and_reports_their_spread() {
    let members: Vec<NarxModel> = (0..3).map(|i| seeded(lags2(), 6, true, false, 4, 100 + i)).collect();
    let singles: Vec<Surrogate> = members.iter().map(|m| Surrogate::new(m.clone(), 0.5).unwrap()).collect();
    let k = Some([-10.0, -5.0, -40.0, -6.0]);
    let mut e = ensemble_env(&members, f64::INFINITY, k);
    let start = [0.01, 0.0, -0.02, 0.01];
    e.reset(start).unwrap();
    // Each member's own state, advanced by hand on the shared history.
    let mut parts: Vec<Vec<f64>> = singles.iter().map(|s| vec![0.0; s.state_len()]).collect();
    let c = config(k);
    for (s, part) in singles.iter().zip(&mut parts) {
        s.start(&start, c.dt, |st| c.applied_voltage(st, 0.0), part).unwrap();
    }
    let spans: Vec<f64> = (0..4).map(|c| members[0].output_map.xmax[c] - members[0].output_map.xmin[c]).collect();
    for (k, u) in voltages(50).into_iter().enumerate() {
        let observed = e.state();
        let voltage = c.applied_voltage(&observed, u);
        let mut predictions = vec![];
        for (s, part) in singles.iter().zip(&parts) {
            let (mut next, mut normalised) = ([0.0; 4], [0.0; 4]);
            s.predict(part, voltage, &mut s.scratch(), &mut next, &mut normalised);
            predictions.push(next);
        }
        let mean: [f64; 4] = std::array::from_fn(|c| predictions.iter().map(|p| p[c]).sum::<f64>() / 3.0);
        let spread = (0..4)
            .map(|c| (predictions.iter().map(|p| (p[c] - mean[c]).powi(2)).sum::<f64>() / 3.0).sqrt() / spans[c])
            .fold(0.0, f64::max);
        let t = e.step(u).unwrap();
        assert!(t.out_of_domain.is_none(), "step {k}: {t:?}");
        assert_eq!(t.state, mean, "step {k}: the state is the members' mean");
        assert!((t.uncertainty - spread).abs() <= 1e-15 * spread.max(1.0), "step {k}: {} vs {spread}", t.uncertainty);
        assert!(t.uncertainty > 0.0 && !t.too_uncertain);
        for (s, part) in singles.iter().zip(&mut parts) {
            s.shift(part, voltage, &mean, &s.normalise_state(&mean));
        }
        assert_eq!(e.delay_lines(), parts.concat().as_slice(), "step {k}: every member holds the mean");
    }
}

#[test]
fn one_member_is_its_surrogate_bit_for_bit_and_copies_agree() {
    let m = seeded(lags2(), 6, true, false, 4, 7);
    let (mut alone, mut one, mut copies) = (
        env(&m, 0.5, None),
        ensemble_env(std::slice::from_ref(&m), 0.0, None),
        ensemble_env(&[m.clone(), m.clone()], 0.0, None),
    );
    let start = [0.01, 0.02, -0.01, 0.0];
    for e in [&mut alone, &mut one, &mut copies] {
        e.reset(start).unwrap();
    }
    for u in voltages(100) {
        let (a, b, c) = (alone.step(u).unwrap(), one.step(u).unwrap(), copies.step(u).unwrap());
        assert_eq!(a, b, "one member: the same transition, uncertainty 0 (not above a limit of 0)");
        assert_eq!(c.uncertainty, 0.0, "identical members agree exactly");
        for i in 0..4 {
            assert!((a.state[i] - c.state[i]).abs() < 1e-12 * (1.0 + a.state[i].abs()), "{a:?} {c:?}");
        }
    }
}

#[test]
fn an_uncertainty_above_the_limit_truncates_after_the_step() {
    let members: Vec<NarxModel> = (0..2).map(|i| seeded(lags2(), 6, true, false, 4, 200 + i)).collect();
    let mut free = ensemble_env(&members, f64::INFINITY, None);
    free.reset([0.0; 4]).unwrap();
    let first = free.step(2.0).unwrap().uncertainty;
    assert!(first > 0.0);
    let mut limited = ensemble_env(&members, first * 0.5, None);
    limited.reset([0.0; 4]).unwrap();
    let t = limited.step(2.0).unwrap();
    assert!(t.too_uncertain && t.out_of_domain.is_none(), "{t:?}");
    assert_eq!(limited.state(), t.state, "the step happened");
    assert!(limited.time() > 0.0);
}

#[test]
fn bad_ensembles_and_limits_are_named() {
    let e = Ensemble::new(vec![]).unwrap_err();
    assert_eq!(e.field(), "members");
    let a = seeded(lags2(), 4, true, false, 4, 1);
    let mut b = a.clone();
    for c in 0..4 {
        b.output_map.xmin[c] += 100.0;
        b.output_map.xmax[c] += 100.0;
    }
    let disjoint = vec![Surrogate::new(a.clone(), 0.1).unwrap(), Surrogate::new(b, 0.1).unwrap()];
    let e = Ensemble::new(disjoint).unwrap_err();
    assert!(e.field() == "members" && e.to_string().contains("do not overlap"), "{e}");
    for bad in [f64::NAN, -1.0] {
        let one = Arc::new(Ensemble::new(vec![Surrogate::new(a.clone(), 0.1).unwrap()]).unwrap());
        let e = SurrogateEnvCore::with_ensemble(one, config(None), bad).unwrap_err();
        assert_eq!(e.field(), "uncertainty_limit", "{e}");
    }
}

#[test]
fn an_ensemble_start_from_history_gives_each_member_the_tail_it_reads() {
    let short = seeded(Lags { input: 1, output: vec![1; 4] }, 4, true, false, 4, 3);
    let long = seeded(Lags { input: 3, output: vec![3; 4] }, 4, true, false, 4, 4);
    let ens =
        Ensemble::new(vec![Surrogate::new(short.clone(), 0.5).unwrap(), Surrogate::new(long.clone(), 0.5).unwrap()])
            .unwrap();
    assert_eq!(ens.history_len(), 3);
    let y = [[0.0, 0.01, 0.0, 0.02], [0.001, 0.01, 0.002, 0.02], [0.002, 0.01, 0.004, 0.02]];
    let u = [0.5, -0.5];
    let mut state = vec![0.0; ens.state_len()];
    ens.start_from_history(&y, &u, &mut state).unwrap();
    let (s0, s1) = (Surrogate::new(short, 0.5).unwrap(), Surrogate::new(long, 0.5).unwrap());
    let (mut p0, mut p1) = (vec![0.0; s0.state_len()], vec![0.0; s1.state_len()]);
    s0.start_from_history(&y[2..], &[], &mut p0).unwrap();
    s1.start_from_history(&y, &u, &mut p1).unwrap();
    assert_eq!(state, [p0, p1].concat());
    // A start outside the common domain leaves the state whole.
    let before = state.clone();
    assert!(ens.start(&[5.0, 0.0, 0.0, 0.0], 0.01, |_| 0.0, &mut state).is_err());
    assert_eq!(state, before);
}
