use servo_plant::{preset, ParamError, Params, Plant, PRESETS};

fn paper() -> Plant {
    Plant::new(Params::PAPER).unwrap()
}

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

#[test]
fn derived_coefficients_match_model_md() {
    let p = paper();
    assert!(rel(p.reflected_inertia, 130.0) < 1e-12);
    assert!(rel(p.beta, 2_755.714_285_714) < 1e-9, "beta = {}", p.beta);
    assert!(rel(p.alpha, 16.428_571_428) < 1e-9, "alpha = {}", p.alpha);

    let q = Plant::new(preset("quanser-ip02").unwrap().params).unwrap();
    assert!(rel(q.alpha, 1.7235) < 1e-3, "alpha = {}", q.alpha);
    assert!(rel(q.beta, 12.02) < 1e-3, "beta = {}", q.beta);
    assert!(rel(q.reflected_inertia, 0.1331) < 1e-3, "Jr = {}", q.reflected_inertia);
}

#[test]
fn energy_is_conserved_without_damping() {
    for preset in PRESETS {
        let mut params = preset.params;
        for name in ["Bm", "Kb", "Bp", "Beq"] {
            params.set(name, 0.0).unwrap();
        }
        let plant = Plant::new(params).unwrap();
        // A large swing exercises the nonlinear terms: start at 0.5 rad with cart and pendulum moving.
        let mut s = [0.0, 0.02, 0.5, -0.3];
        let e0 = plant.energy(&s);
        for _ in 0..1000 {
            s = plant.step(&s, 0.0, 0.01, 2);
        }
        let drift = rel(plant.energy(&s), e0);
        assert!(drift < 1e-6, "{}: relative energy drift {drift:e} over 10 s", preset.name);
        assert!(s[2].abs() > 0.1, "the pendulum should have swung: {s:?}");
    }
}

#[test]
fn damping_dissipates_energy() {
    let plant = paper();
    let mut s = [0.0, 0.0, 0.5, 0.0];
    let e0 = plant.energy(&s);
    for _ in 0..100 {
        s = plant.step(&s, 0.0, 0.01, 2);
    }
    assert!(plant.energy(&s) < e0 - 1e-6);
}

#[test]
fn rk4_converges_at_fourth_order() {
    let plant = paper();
    let s0 = [0.01, 0.0, 0.05, 0.0];
    let run = |substeps: u32| {
        let mut s = s0;
        for _ in 0..50 {
            s = plant.step(&s, 3.0, 0.01, substeps);
        }
        s
    };
    let fine = run(64);
    let e1 = (run(1)[2] - fine[2]).abs();
    let e2 = (run(2)[2] - fine[2]).abs();
    let order = (e1 / e2).log2();
    assert!((3.5..4.5).contains(&order), "observed order {order} (errors {e1:e}, {e2:e})");
}

#[test]
fn upright_is_an_equilibrium_and_gravity_tips_a_leaning_pendulum() {
    let plant = paper();
    assert_eq!(plant.derivative(&[0.3, 0.0, 0.0, 0.0], 0.0), [0.0; 4]);
    let d = plant.derivative(&[0.0, 0.0, 0.1, 0.0], 0.0);
    assert!(d[3] > 0.0, "theta > 0 must accelerate away from upright");
    // Positive voltage pushes the cart toward +x and tips the pendulum back (eq. 5).
    let d = plant.derivative(&[0.0; 4], 1.0);
    assert!(d[1] > 0.0 && d[3] < 0.0);
}

#[test]
fn invalid_parameters_are_rejected_by_name() {
    let mut p = Params::PAPER;
    for (name, bad) in [("M", -1.0), ("l", 0.0), ("m", f64::NAN), ("Ra", 0.0), ("Bm", -0.1), ("J", f64::INFINITY)] {
        let err = p.set(name, bad).unwrap_err();
        let text = err.to_string();
        assert!(text.contains(&format!("`{name}`")), "{text}");
        assert!(matches!(err, ParamError::OutOfRange { .. }));
    }
    assert_eq!(p, Params::PAPER, "failed sets leave the parameters unchanged");
    assert!(matches!(p.set("mass", 1.0), Err(ParamError::Unknown { .. })));

    let mut raw = Params::PAPER;
    raw.cart_mass = -2.0;
    let err = Plant::new(raw).unwrap_err();
    assert!(err.to_string().contains("`M`"), "{err}");
    // Zero damping is allowed (the energy test needs it).
    p.set("Bm", 0.0).unwrap();
    p.set("Kb", 0.0).unwrap();
    assert!(Plant::new(p).is_ok());
}

#[test]
fn get_and_set_round_trip_every_parameter() {
    let mut p = Params::PAPER;
    for (i, (name, value)) in Params::PAPER.to_vec().into_iter().enumerate() {
        let new = value + 1.0 + i as f64;
        p.set(name, new).unwrap();
        assert_eq!(p.get(name).unwrap(), new);
    }
    assert_eq!(p.to_vec().len(), 14);
}

/// `step_many` on every instruction set gives `Plant::step`'s bits, for mixed parameters, states
/// (angles past the reduction limit included) and voltages, at sizes that leave remainders.
#[test]
fn step_many_is_plant_step_bit_for_bit() {
    use servo_plant::{step_many, step_many_with, Simd};
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut uniform = |lo: f64, hi: f64| {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        lo + (hi - lo) * (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for n in [1, 3, 4, 7, 8, 13, 37] {
        let plants: Vec<Plant> = (0..n)
            .map(|i| {
                let mut p = PRESETS[i % 2].params;
                p.set("M", uniform(0.5, 2.0)).unwrap();
                p.set("Bp", uniform(0.0, 0.01)).unwrap();
                p.set("J", uniform(0.0, 0.01)).unwrap();
                Plant::new(p).unwrap().with_portable_trig(i % 3 != 0) // step_many is portable either way
            })
            .collect();
        let states: Vec<[f64; 4]> = (0..n)
            .map(|i| {
                let theta = match i % 9 {
                    0 => uniform(-2e5, 2e5),
                    1 => uniform(-50.0, 50.0),
                    _ => uniform(-0.3, 0.3),
                };
                [uniform(-0.5, 0.5), uniform(-1.0, 1.0), theta, uniform(-3.0, 3.0)]
            })
            .collect();
        let voltages: Vec<f64> = (0..n).map(|_| uniform(-24.0, 24.0)).collect();
        for substeps in [1, 2, 3] {
            let expected: Vec<[f64; 4]> = (0..n)
                .map(|i| plants[i].with_portable_trig(true).step(&states[i], voltages[i], 0.01, substeps))
                .collect();
            for simd in [Simd::Baseline, Simd::Avx2, Simd::Avx512] {
                let mut got = states.clone();
                step_many_with(simd, &plants, &mut got, &voltages, 0.01, substeps);
                for (g, e) in got.iter().zip(&expected) {
                    assert_eq!(g.map(f64::to_bits), e.map(f64::to_bits), "{simd:?}, n = {n}, substeps = {substeps}");
                }
            }
            let mut got = states.clone();
            step_many(&plants, &mut got, &voltages, 0.01, substeps);
            assert_eq!(got, expected);
        }
    }
}

/// The default (`libm`) and the portable sine and cosine give the same trajectory to rounding.
#[test]
fn portable_trig_agrees_with_libm_to_rounding() {
    let libm = paper();
    let portable = paper().with_portable_trig(true);
    assert!(!libm.portable_trig() && portable.portable_trig());
    let (mut a, mut b) = ([0.0, 0.0, 0.05, 0.0], [0.0, 0.0, 0.05, 0.0]);
    for k in 0..500 {
        let v = 5.0 * ((k as f64) * 0.37).sin();
        a = libm.step(&a, v, 0.01, 2);
        b = portable.step(&b, v, 0.01, 2);
    }
    for i in 0..4 {
        assert!((a[i] - b[i]).abs() <= 1e-12 * a[i].abs().max(1.0), "state {i}: {} vs {}", a[i], b[i]);
    }
}

#[test]
fn parameters_whose_coefficients_overflow_or_vanish_are_named() {
    for (name, value) in [("Ki", 1e308), ("m", 1e-308), ("l", 1e308), ("Ra", 1e-308)] {
        let mut p = Params::PAPER;
        p.set(name, value).unwrap(); // within its own bound
        let e = Plant::new(p).unwrap_err();
        assert!(matches!(e, ParamError::Derived { .. }), "{name}: {e}");
        assert_eq!(e.field(), name, "{e}");
    }
    // An immovable cart is extreme but usable.
    let mut heavy = Params::PAPER;
    heavy.set("M", 1e308).unwrap();
    assert!(Plant::new(heavy).is_ok());
}

#[test]
fn fastest_rate_bounds_the_damping_and_the_fall() {
    let p = paper();
    // beta (M + m + Jr)^-1 is the cart's drag rate, sqrt(g / l) roughly the fall's.
    let rate = p.fastest_rate();
    assert!(rate > p.beta / (131.204) && rate < 40.0, "{rate}");
    let mut massless = Params::PAPER;
    massless.set("Jm", 0.0).unwrap();
    let fast = Plant::new(massless).unwrap().fastest_rate();
    assert!(fast > 2_000.0, "a massless rotor leaves only M + m for the drag: {fast}");
}
