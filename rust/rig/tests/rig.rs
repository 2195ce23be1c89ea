//! The rig's parts against what they claim: the estimator's transfer function, the delay in
//! samples, the deadband, the mismatch draw, the episode snapshot.

use num_complex::Complex64;
use servo_plant::{preset, PARAM_INFO};
use servo_rig::{Actuation, DelayLine, Estimator, Mismatch, RigConfig, RigState, Sensing, IP02_SPREAD};
use std::f64::consts::PI;

/// The continuous filter at `s`.
fn continuous(e: &Estimator, s: Complex64) -> Complex64 {
    let (num, den) = e.continuous();
    let poly = |c: &[f64]| c.iter().fold(Complex64::new(0.0, 0.0), |acc, &v| acc * s + v);
    poly(&num) / poly(&den)
}

/// Steady-state gain of the discrete filter at `freq_hz`, measured by feeding a sine and
/// projecting the output on sine and cosine over whole periods.
fn measured_response(e: &Estimator, dt: f64, freq_hz: f64) -> Complex64 {
    let mut f = e.filter(dt);
    let w = 2.0 * PI * freq_hz;
    let settle = (5.0 / (e.cutoff_hz * dt)) as usize + 2000;
    let periods = (50.0 / (freq_hz * dt)).round() as usize;
    let (mut c, mut s) = (0.0, 0.0);
    for k in 0..settle + periods {
        let y = f.update((w * k as f64 * dt).sin());
        if k >= settle {
            let phase = w * k as f64 * dt;
            s += y * phase.sin();
            c += y * phase.cos();
        }
    }
    // y = |H| sin(wt + phi) = Re(H) sin + Im(H) cos.
    Complex64::new(2.0 * s / periods as f64, 2.0 * c / periods as f64)
}

#[test]
fn the_estimator_is_its_transfer_function_under_tustin() {
    let dt = 2e-3;
    for e in [
        Estimator { order: 1, cutoff_hz: 30.0, damping: 1.0 },
        Estimator { order: 2, cutoff_hz: 50.0, damping: 0.9 },
        Estimator { order: 2, cutoff_hz: 20.0, damping: 0.5 },
    ] {
        for freq in [0.5, 3.0, 12.5, 40.0, 100.0] {
            let got = measured_response(&e, dt, freq);
            // Tustin maps digital frequency w to analogue (2 / T) tan(w T / 2).
            let warped = 2.0 / dt * (PI * freq * dt).tan();
            let want = continuous(&e, Complex64::new(0.0, warped));
            assert!((got - want).norm() < 2e-3 * want.norm().max(1.0), "{e:?} at {freq} Hz: {got} vs {want}");
        }
        // Below the cutoff it differentiates: H(jw) ~ jw.
        let slow = continuous(&e, Complex64::new(0.0, 2.0 * PI * 0.5));
        assert!((slow / Complex64::new(0.0, 2.0 * PI * 0.5) - 1.0).norm() < 0.05);
    }
}

#[test]
fn a_ramp_is_differentiated_exactly_and_rest_reads_zero() {
    let dt = 1e-2;
    let mut f = Estimator { order: 2, cutoff_hz: 20.0, damping: 0.9 }.filter(dt);
    f.rest_at(0.25);
    for _ in 0..50 {
        assert!(f.update(0.25).abs() < 1e-15, "at rest the estimate is 0");
    }
    let mut y = 0.0;
    for k in 1..=400 {
        y = f.update(0.25 + 0.3 * k as f64 * dt);
    }
    assert!((y - 0.3).abs() < 1e-12, "ramp of 0.3 m/s read as {y}");
}

#[test]
fn the_delay_is_exact_in_whole_samples() {
    for whole in [0usize, 1, 3] {
        let mut line = DelayLine::new(&Actuation { delay_samples: whole as f64, deadband: 0.0, voltage_offset: 0.0 });
        let sent: Vec<f64> = (1..=20).map(|k| k as f64).collect();
        for (k, &u) in sent.iter().enumerate() {
            let s = line.push(u);
            let expected = if k >= whole { sent[k - whole] } else { 0.0 };
            assert_eq!((s.fraction, s.second), (0.0, expected), "delay {whole}, sample {k}");
        }
    }
}

#[test]
fn a_fractional_delay_switches_within_the_period() {
    let mut line = DelayLine::new(&Actuation { delay_samples: 1.25, deadband: 0.0, voltage_offset: 0.0 });
    let got: Vec<_> = (1..=5).map(|k| line.push(k as f64)).collect();
    // Period k: the command of k - 2 for its first quarter, then that of k - 1.
    for (k, s) in got.iter().enumerate() {
        let old = if k >= 2 { (k - 1) as f64 } else { 0.0 };
        let new = if k >= 1 { k as f64 } else { 0.0 };
        assert_eq!((s.first, s.fraction, s.second), (old, 0.25, new), "period {k}");
    }
}

#[test]
fn the_deadband_removes_its_width_and_keeps_the_sign() {
    let a = Actuation { delay_samples: 0.0, deadband: 0.3, voltage_offset: 0.0 };
    assert_eq!(a.amplify(0.2), 0.0);
    assert_eq!(a.amplify(-0.3), 0.0);
    assert!((a.amplify(1.0) - 0.7).abs() < 1e-15 && (a.amplify(-2.0) + 1.7).abs() < 1e-15);
    assert_eq!(Actuation::IDEAL.amplify(-0.01), -0.01);
    // The offset is added after the deadband, inside it too; none adds nothing (not even -0.0 + 0.0).
    let biased = Actuation { voltage_offset: 0.02, ..a };
    assert_eq!(biased.amplify(0.2), 0.02);
    assert!((biased.amplify(1.0) - 0.72).abs() < 1e-15);
    assert_eq!(Actuation::IDEAL.amplify(-0.0).to_bits(), (-0.0f64).to_bits());
    let bad = RigConfig { actuation: Actuation { voltage_offset: f64::NAN, ..a }, ..RigConfig::IP02 };
    assert_eq!(bad.validate(0.002).unwrap_err().field(), "voltage_offset");
}

#[test]
fn mismatch_is_seeded_and_within_its_spread() {
    let nominal = preset("quanser-ip02").unwrap().params;
    let m = Mismatch { spread: IP02_SPREAD, seed: 5 };
    let a = m.draw(&nominal).unwrap();
    assert_eq!(a, m.draw(&nominal).unwrap(), "the same seed, the same rig");
    assert_ne!(a, Mismatch { seed: 6, ..m }.draw(&nominal).unwrap());
    let mut moved = 0;
    for (info, s) in PARAM_INFO.iter().zip(IP02_SPREAD) {
        let (v, n) = (a.get(info.name).unwrap(), nominal.get(info.name).unwrap());
        assert!((v - n).abs() <= s * n.abs() * (1.0 + 1e-12), "{}: {v} from {n}", info.name);
        if s == 0.0 {
            assert_eq!(v, n, "{} has no spread", info.name);
        } else if n != 0.0 {
            moved += (v != n) as usize;
        }
    }
    assert!(moved >= 10, "{moved} parameters moved");
    // One spread changed leaves the other draws alone.
    let mut spread = IP02_SPREAD;
    spread[0] = 0.0;
    let b = Mismatch { spread, seed: 5 }.draw(&nominal).unwrap();
    assert_eq!(b.length, a.length);
    assert_eq!(b.cart_mass, nominal.cart_mass);
    let e = Mismatch { spread: [1.5; 14], seed: 0 }.draw(&nominal).unwrap_err();
    assert_eq!(e.field(), "spread");
}

#[test]
fn a_rig_episode_snapshot_restores_exactly() {
    let dt = 2e-3;
    let config = RigConfig {
        sensing: Sensing { x_noise_std: 1e-5, theta_noise_std: 1e-4, ..RigConfig::IP02.sensing },
        actuation: Actuation { delay_samples: 2.5, deadband: 0.05, voltage_offset: 0.0 },
        ..RigConfig::IP02
    };
    let mut a = RigState::new(config, dt).unwrap();
    a.reset(&[0.01, 0.0, 0.02, 0.0], 9);
    for k in 0..30 {
        a.actuate(k as f64 * 0.1);
        a.measure(&[0.01 + 1e-3 * k as f64, 0.0, 0.02 - 1e-3 * k as f64, 0.0]);
    }
    let mut b = RigState::new(config, dt).unwrap();
    b.restore(&a.snapshot()).unwrap();
    assert_eq!(a.snapshot(), b.snapshot());
    for k in 0..30 {
        assert_eq!(a.actuate(-(k as f64)), b.actuate(-(k as f64)));
        let s = [0.02, 0.0, -0.01 * k as f64, 0.0];
        assert_eq!(a.measure(&s), b.measure(&s));
    }
    assert_eq!(b.restore(&[0.0; 3]).unwrap_err().field(), "rig_state");
}

#[test]
fn settings_are_checked_by_name() {
    let dt = 1e-2;
    for (config, field) in [
        (RigConfig { sensing: Sensing { x_resolution: -1.0, ..Sensing::EXACT }, ..RigConfig::IP02 }, "x_resolution"),
        (RigConfig { sensing: Sensing { theta_offset: 7.0, ..Sensing::EXACT }, ..RigConfig::IP02 }, "theta_offset"),
        (
            RigConfig { estimator: Estimator { order: 3, ..RigConfig::IP02.estimator }, ..RigConfig::IP02 },
            "estimator_order",
        ),
        (
            RigConfig { estimator: Estimator { cutoff_hz: 60.0, ..RigConfig::IP02.estimator }, ..RigConfig::IP02 },
            "estimator_cutoff_hz",
        ),
        (
            RigConfig {
                actuation: Actuation { delay_samples: f64::NAN, deadband: 0.0, voltage_offset: 0.0 },
                ..RigConfig::IP02
            },
            "delay_samples",
        ),
        (
            RigConfig {
                actuation: Actuation { delay_samples: 0.0, deadband: -1.0, voltage_offset: 0.0 },
                ..RigConfig::IP02
            },
            "deadband",
        ),
    ] {
        let e = RigState::new(config, dt).unwrap_err();
        assert_eq!(e.field(), field, "{e}");
        assert!(e.to_string().contains(field), "{e}");
    }
    let e = RigState::new(
        RigConfig { estimator: Estimator { cutoff_hz: 60.0, ..RigConfig::IP02.estimator }, ..RigConfig::IP02 },
        dt,
    )
    .unwrap_err();
    assert!(e.to_string().contains("50 Hz"), "{e}");
}

#[test]
fn a_replayed_window_is_the_rig_run_open_loop_from_its_start() {
    use servo_plant::{Friction, Plant};
    use servo_rig::{replay_windows, Segments, Window};
    let plant = Plant::new(preset("quanser-ip02").unwrap().params)
        .unwrap()
        .with_friction(Friction { cart_coulomb: 0.4, ..Friction::NONE })
        .unwrap();
    let actuation = Actuation { delay_samples: 1.5, deadband: 0.1, voltage_offset: 0.0 };
    let (dt, substeps) = (2e-3, 2);
    let commands: Vec<f64> = (0..200).map(|k| 2.0 * (k as f64 * 0.11).sin()).collect();
    // The reference: the whole log through one delay line from sample 0.
    let mut line = DelayLine::new(&actuation);
    let mut states = vec![[0.0, 0.0, std::f64::consts::PI, 0.0]];
    for &u in &commands {
        // By hand: the delayed commands through the deadband.
        let s = line.push(u);
        let seg =
            Segments { first: actuation.amplify(s.first), fraction: s.fraction, second: actuation.amplify(s.second) };
        states.push(seg.step(&plant, states.last().unwrap(), dt, substeps));
    }
    let windows = [Window { start: 2, state: states[2] }, Window { start: 150, state: states[150] }];
    let out = replay_windows(&plant, &actuation, dt, substeps, &commands, &windows, 40).unwrap();
    for (w, window) in windows.iter().enumerate() {
        for i in 0..40 {
            assert_eq!(out[w * 40 + i], states[window.start + 1 + i], "window {w}, sample {i}");
        }
    }
    let early = [Window { start: 1, state: states[1] }];
    assert_eq!(replay_windows(&plant, &actuation, dt, substeps, &commands, &early, 40).unwrap_err().field(), "windows");
    let late = [Window { start: 190, state: states[190] }];
    assert_eq!(replay_windows(&plant, &actuation, dt, substeps, &commands, &late, 40).unwrap_err().field(), "windows");
}

#[test]
fn replays_do_not_depend_on_the_thread_count() {
    use servo_plant::Plant;
    use servo_rig::{replay_windows, replay_windows_threaded, Window};
    let plant = Plant::new(preset("quanser-ip02").unwrap().params).unwrap();
    let actuation = Actuation { delay_samples: 1.0, deadband: 0.0, voltage_offset: 0.0 };
    let commands: Vec<f64> = (0..400).map(|k| (k as f64 * 0.3).cos()).collect();
    let windows: Vec<Window> =
        (0..7).map(|i| Window { start: 2 + 50 * i, state: [0.0, 0.01 * i as f64, 3.0, 0.0] }).collect();
    let one = replay_windows(&plant, &actuation, 2e-3, 2, &commands, &windows, 30).unwrap();
    for threads in [2, 3, 8, 16] {
        assert_eq!(
            one,
            replay_windows_threaded(&plant, &actuation, 2e-3, 2, &commands, &windows, 30, threads).unwrap()
        );
    }
}
