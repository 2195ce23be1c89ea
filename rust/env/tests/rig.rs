//! `EnvCore` on a rig: the observation is the rig's, the state the truth, the delay shifts the
//! actions by whole samples exactly, a fractional one splits the period, and the LSVF acts on
//! the estimate.

use servo_control::{linearize, place_poles, DEFAULT_POLES};
use servo_env::{EnvConfig, EnvCore, RigConfig};
use servo_plant::{preset, Friction, Plant};
use servo_rig::{Actuation, Estimator, Sensing};

fn ip02() -> Plant {
    Plant::new(preset("quanser-ip02").unwrap().params).unwrap()
}

/// A rig that only delays (exact sensing, no friction).
fn delay_only(delay_samples: f64) -> RigConfig {
    RigConfig {
        sensing: Sensing::EXACT,
        actuation: Actuation { delay_samples, deadband: 0.0, voltage_offset: 0.0 },
        friction: Friction::NONE,
        ..RigConfig::IP02
    }
}

fn actions(n: usize) -> Vec<f64> {
    (0..n).map(|k| 4.0 * ((k as f64) * 0.7).sin()).collect()
}

#[test]
fn a_whole_delay_shifts_the_actions_by_that_many_samples_exactly() {
    let config = EnvConfig { theta_limit: f64::INFINITY, x_limit: f64::INFINITY, ..EnvConfig::default() };
    for whole in [1usize, 3] {
        let mut rig = EnvCore::with_rig(ip02(), config, delay_only(whole as f64)).unwrap();
        let mut plain = EnvCore::new(ip02(), config).unwrap();
        let start = [0.0, 0.0, std::f64::consts::PI, 0.0];
        rig.reset(start).unwrap();
        plain.reset(start).unwrap();
        let a = actions(60);
        for k in 0..60 {
            let delayed = if k >= whole { a[k - whole] } else { 0.0 };
            let t = rig.step(a[k]).unwrap();
            assert_eq!(t.voltage, a[k], "the transition reports the command sent");
            assert_eq!(t.state, plain.step(delayed).unwrap().state, "delay {whole}, step {k}");
        }
    }
}

#[test]
fn a_fractional_delay_applies_the_old_command_for_its_fraction() {
    let config = EnvConfig { substeps: 4, theta_limit: f64::INFINITY, ..EnvConfig::default() };
    let plant = ip02();
    let mut rig = EnvCore::with_rig(plant, config, delay_only(0.25)).unwrap();
    let mut s = [0.0, 0.0, std::f64::consts::PI, 0.0];
    rig.reset(s).unwrap();
    let a = actions(40);
    let mut previous = 0.0;
    for &u in &a {
        let mid = plant.step(&s, previous, 0.25 * config.dt, 1);
        s = plant.step(&mid, u, 0.75 * config.dt, 3);
        assert_eq!(rig.step(u).unwrap().state, s);
        previous = u;
    }
}

#[test]
fn the_observation_is_what_the_encoders_and_the_estimator_give() {
    let config = EnvConfig { dt: 2e-3, theta_limit: f64::INFINITY, x_limit: f64::INFINITY, ..EnvConfig::default() };
    let rig = RigConfig::IP02;
    let mut env = EnvCore::with_rig(ip02(), config, rig).unwrap();
    let start = [0.01, 0.2, 3.0, -0.5];
    env.reset(start).unwrap();
    let q = (rig.sensing.x_resolution, rig.sensing.theta_resolution);
    let first = env.observation();
    assert_eq!(first, [(0.01 / q.0).round() * q.0, 0.0, (3.0 / q.1).round() * q.1, 0.0], "velocities start at 0");
    assert_eq!(env.state(), start, "the state is the truth");
    let mut filter = (rig.estimator.filter(config.dt), rig.estimator.filter(config.dt));
    filter.0.rest_at(first[0]);
    filter.1.rest_at(first[2]);
    for k in 0..300 {
        let t = env.step(2.0 * ((k as f64) * 0.05).sin()).unwrap();
        let (x, theta) = ((t.state[0] / q.0).round() * q.0, (t.state[2] / q.1).round() * q.1);
        assert_eq!(t.observation, [x, filter.0.update(x), theta, filter.1.update(theta)], "step {k}");
        assert_eq!(t.observation, env.observation());
        assert_eq!(t.state, env.state());
    }
    // The estimate follows the true velocity (within the filter's lag and the counting noise).
    let (obs, s) = (env.observation(), env.state());
    assert!((obs[3] - s[3]).abs() < 0.3 * s[3].abs().max(0.5), "{obs:?} vs {s:?}");
}

#[test]
fn the_lsvf_holds_the_rig_acting_on_its_estimate() {
    let plant = ip02();
    let (a, b) = linearize(&plant);
    let k = place_poles(&a, &b, &DEFAULT_POLES).unwrap();
    let gain = [k[0], k[1], k[2], k[3]];
    let config = EnvConfig { dt: 2e-3, controller: Some(gain), ..EnvConfig::default() };
    let mut env = EnvCore::with_rig(plant, config, RigConfig::IP02).unwrap();
    env.reset([0.0, 0.0, 0.02, 0.0]).unwrap();
    for step in 0..5000 {
        let obs = env.observation();
        let expected =
            (-(gain[0] * obs[0] + gain[1] * obs[1] + gain[2] * obs[2] + gain[3] * obs[3])).clamp(-24.0, 24.0);
        let t = env.step(0.0).unwrap();
        assert_eq!(t.voltage, expected, "the LSVF acts on the observation");
        assert!(!t.terminated, "fell at step {step}: {:?}", t.state);
    }
    // Dry friction, counting and the delay leave a small limit cycle, not the exact upright.
    assert!(env.state()[2].abs() < 0.05, "{:?}", env.state());
}

#[test]
fn rig_settings_are_checked_by_name() {
    let config = EnvConfig::default();
    let bad = RigConfig { estimator: Estimator { cutoff_hz: 80.0, ..RigConfig::IP02.estimator }, ..RigConfig::IP02 };
    let e = EnvCore::with_rig(ip02(), config, bad).unwrap_err();
    assert_eq!(e.field(), "estimator_cutoff_hz", "{e}");
    let bad = RigConfig { friction: Friction { cart_coulomb: -0.1, ..Friction::NONE }, ..RigConfig::IP02 };
    assert_eq!(EnvCore::with_rig(ip02(), config, bad).unwrap_err().field(), "Fc");
    // Friction steep enough for RK4 to need more substeps names them.
    let stiff = RigConfig {
        friction: Friction { cart_coulomb: 5.0, cart_stick_velocity: 1e-5, ..Friction::NONE },
        ..RigConfig::IP02
    };
    assert_eq!(EnvCore::with_rig(ip02(), config, stiff).unwrap_err().field(), "substeps");
}
