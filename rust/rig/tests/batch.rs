//! `RigBatch` against one `RigState` per sub-env: the same commands, true states and resets give
//! the same segments, observations and snapshots, bit for bit.

use servo_plant::State;
use servo_rig::{Actuation, RigBatch, RigConfig, RigState, Sensing};

fn noisy() -> RigConfig {
    RigConfig {
        sensing: Sensing { x_noise_std: 3e-5, theta_noise_std: 2e-3, x_offset: 1e-4, ..RigConfig::IP02.sensing },
        actuation: Actuation { delay_samples: 2.25, deadband: 0.1, voltage_offset: 0.0 },
        ..RigConfig::IP02
    }
}

fn truth(i: usize, k: usize) -> State {
    let t = k as f64 * 0.01 + i as f64;
    [0.2 * t.sin(), 0.3 * t.cos(), 0.1 * (1.3 * t).sin(), -0.5 * (0.7 * t).cos()]
}

#[test]
fn a_batch_is_one_rig_state_per_sub_env_bit_for_bit() {
    // 11: SIMD groups of 8 or 4 and a remainder.
    let (n, dt) = (11, 0.002);
    let mut batch = RigBatch::new(noisy(), dt, n).unwrap();
    let mut singles: Vec<RigState> = (0..n).map(|_| RigState::new(noisy(), dt).unwrap()).collect();
    let mut run = batch.run();
    for (i, s) in singles.iter_mut().enumerate() {
        assert_eq!(run.reset(i, &truth(i, 0), 100 + i as u64), s.reset(&truth(i, 0), 100 + i as u64));
    }
    let (mut first, mut second) = (vec![0.0; n], vec![0.0; n]);
    for k in 1..400 {
        let commanded: Vec<f64> = (0..n).map(|i| 3.0 * ((k * (i + 1)) as f64 * 0.3).sin()).collect();
        let mut run = batch.next_sample();
        let fraction = run.actuate(&commanded, &mut first, &mut second);
        let states: Vec<State> = (0..n).map(|i| truth(i, k)).collect();
        run.measure(&states);
        for (i, s) in singles.iter_mut().enumerate() {
            let seg = s.actuate(commanded[i]);
            assert_eq!(
                (first[i], fraction, second[i]),
                (seg.first, seg.fraction, seg.second),
                "sub-env {i} sample {k}"
            );
            assert_eq!(run.observation(i), s.measure(&states[i]), "sub-env {i} sample {k}");
        }
        // Now and then a sub-env starts over.
        if k % 37 == 0 {
            let i = k % n;
            assert_eq!(run.reset(i, &truth(i, k), k as u64), singles[i].reset(&truth(i, k), k as u64));
        }
    }
    for (i, s) in singles.iter().enumerate() {
        assert_eq!(batch.snapshot(i), s.snapshot(), "sub-env {i}");
    }
    // A RigState's snapshot restores into the batch; a short one is refused.
    let mut other = RigBatch::new(noisy(), dt, n).unwrap();
    for (i, s) in singles.iter().enumerate() {
        other.restore(i, &s.snapshot()).unwrap();
    }
    assert_eq!(other.observations(), batch.observations());
    let mut short = singles[0].snapshot();
    short.pop();
    assert_eq!(other.restore(0, &short).unwrap_err().field(), "rig_state");
}
