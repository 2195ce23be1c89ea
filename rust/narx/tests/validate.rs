//! `NarxModel::validate` on models assembled from parts read from a file: every count, length and
//! range is checked without arithmetic that could overflow, so nothing later indexes out of bounds.

use nalgebra::DVector;
use servo_narx::{Lags, MapMinMax, NarxModel, Network};

/// A 1-in 4-out paper network, lags 1 (5 regressors), 2 hidden neurons: a valid model.
fn good() -> NarxModel {
    let lags = Lags { input: 1, output: vec![1; 4] };
    let n_params = Network::n_params_for(5, 2, 4, false);
    NarxModel {
        input_map: MapMinMax { xmin: vec![-1.0], xmax: vec![1.0] },
        output_map: MapMinMax { xmin: vec![-1.0; 4], xmax: vec![1.0, 2.0, 3.0, -1.0] }, // the last constant
        network: Network { n_in: 5, hidden: 2, n_out: 4, linear: false, weights: DVector::from_element(n_params, 0.1) },
        n_inputs: 1,
        n_outputs: 4,
        lags,
        increment: false,
    }
}

fn field(m: &NarxModel) -> &'static str {
    m.validate().expect_err("an inconsistent model").field()
}

#[test]
fn a_consistent_model_validates() {
    good().validate().expect("valid");
}

#[test]
fn mapminmax_lengths_and_ranges_are_checked() {
    let mut m = good();
    m.output_map.xmax.pop(); // xmin still has 4: used to index out of bounds in simulate
    assert_eq!(field(&m), "mapminmax");
    let mut m = good();
    m.input_map = MapMinMax { xmin: vec![1.0], xmax: vec![-1.0] };
    assert_eq!(field(&m), "input_max");
    for bad in [f64::NAN, f64::INFINITY] {
        let mut m = good();
        m.output_map.xmax[0] = bad;
        assert_eq!(field(&m), "output_max");
    }
    let mut m = good();
    m.output_map = MapMinMax { xmin: vec![-1e308; 4], xmax: vec![1e308; 4] }; // the span overflows
    assert_eq!(field(&m), "output_max");
}

#[test]
fn counts_that_would_wrap_are_refused() {
    // 2^63 + 2 hidden neurons: (n_in + 1) = 6 and n_out = 4 are even, so the wrapping parameter
    // count equals the true one (2 * 6 + 4 * 3 = 24) and the weights' length would pass.
    let mut m = good();
    m.network.hidden = (1usize << 63) + 2;
    assert_eq!(field(&m), "hidden");
    let mut m = good();
    m.lags.input = usize::MAX;
    assert_eq!(field(&m), "output_lags");
    let mut m = good();
    m.n_inputs = 0;
    assert_eq!(field(&m), "n_inputs");
}
