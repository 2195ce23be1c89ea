//! Bare cost of one step of the learned-model env beside one step of the true env (the Rust side
//! of `gym.make`'s step, no Python). Run: `cargo bench -p servo-surrogate`.
//!
//! The model is the default one of `servo-pendulum train` (linear+tansig, 10 hidden neurons, lags
//! 1; its weights and training range copied below), so the hidden layer's `tanh` sees the
//! arguments it sees in use. Both envs run the LSVF with a 0.5 V excitation from a start it
//! recovers from, the paper preset's limits, and reset when an episode ends.
use nalgebra::DVector;
use servo_env::{EnvConfig, EnvCore};
use servo_narx::{Lags, MapMinMax, NarxModel, Network};
use servo_plant::{Params, Plant};
use servo_surrogate::{Surrogate, SurrogateEnvCore};
use std::sync::Arc;

fn main() {
    divan::main();
}

#[rustfmt::skip]
const WEIGHTS: [f64; 124] = [
    0.14639465195167062, 0.003068709948932299, -0.13463459776422376, -1.471389095553552, 0.0009920816357442202,
    -1.8968014829200266, 0.20123709366985934, 1.0368825844777703, 0.7171360171888664, 0.8548575385828981,
    -1.5992342784499562, -1.6736366113501084, 1.4758068196558143, 0.8097524018273417, 0.027398217537819645,
    -0.19309545551776364, 1.3561478353756788, -1.3461295616984337, 0.5582462840383782, -0.051916229515342076,
    -0.13335456824263733, 0.9436793288143356, 2.062313780613516, -1.2873272305049763, 0.03432209811824441,
    -0.00014819198228267162, -0.033036497944631635, 0.2886921772936, 0.014544664328013773, 0.021293248493700574,
    1.219790772165797, 1.189432023033642, -0.018812500060223197, 0.4924592984237558, 0.5436791387077279,
    0.4549096005634699, -0.09088831233177759, 0.006129718665431815, 0.1077120381873152, -1.3792173321733938,
    0.17124288005869664, -1.8267249798592509, -2.010882696692618, 0.30832892833518283, -0.2686375082043302,
    -0.10553007555216089, -0.5033614867391413, -1.5498084315996326, 0.5565360585810478, -1.1310043417336728,
    0.9861579488485973, 1.29122962467243, -1.0294567603949583, 1.761904492753827, 0.15424557020079813,
    0.0007333587431925461, -0.1414149990473577, -1.3732999352767121, -0.04048517114578004, 1.8905019398463547,
    -1.4950966457685683e-07, -7.027581390980777e-08, -5.354771759555746e-08, -9.968283472968946e-08,
    4.679887018176081e-06, -1.236328049253563e-08, 1.8554748652021333e-07, 4.42423776047717e-08,
    -6.484524675948508e-09, -9.277266609349145e-07, -0.0004923534580463208, 0.0013674057843271721,
    1.000000037030747, 0.012076847709903242, -2.196055678188885e-06, -4.139154169123306e-08,
    -3.5771359644734173e-05, 1.4871651998000487e-06, 7.408978300391576e-07, 2.7235401678848267e-06,
    0.0006665766302168518, 9.22909021477577e-08, -1.0097642059605344e-05, -8.546528764352056e-07,
    1.1248411526671287e-08, -3.050572499275375e-05, 0.00771435444920953, 0.1973120959681355,
    -4.109247642977382e-07, 0.810436020051546, -0.00031606698202478337, -1.415211185689568e-05,
    0.0002967188237071659, -4.0363449084188564e-07, -1.995949973179685e-06, 5.600022374528761e-06,
    -0.006568521695075019, -2.0416874951541896e-06, -0.0001467906623617598, -5.928335953602619e-07,
    -1.196607731152428e-06, 0.00031331304397800067, 0.0003632288804525329, -0.0018142312712277546,
    1.2674382252797436e-06, 0.001744564075861334, 1.003438288359598, 0.058452031315659125,
    0.00812855548240364, -4.090083989248266e-06, 4.326933674249147e-06, -5.5552880158213754e-05,
    -0.22082093119189108, 1.595734251810844e-06, -0.002758686151552309, 2.9798496817532363e-06,
    3.151893324526449e-06, 0.008191690915367911, -0.0006170290618720399, -0.05999681060574711,
    -3.596036908392037e-05, 0.057627362971631804, 0.11640218366977702, 1.0047998200892674,
];

/// The LSVF gain of the paper preset's default poles [V/m, V s/m, V/rad, V s/rad].
const GAIN: [f64; 4] = [-103.07638324691379, -249.34126717193408, -407.2884096019367, -74.32773573195458];
const START: [f64; 4] = [0.0, 0.0, 0.01, 0.0];

fn model() -> NarxModel {
    NarxModel {
        lags: Lags { input: 1, output: vec![1; 4] },
        n_inputs: 1,
        n_outputs: 4,
        input_map: MapMinMax { xmin: vec![-24.0], xmax: vec![24.0] },
        output_map: MapMinMax {
            xmin: vec![-0.10896923238386855, -0.14307153041953463, -0.20924848200410762, -1.2118261966631527],
            xmax: vec![0.09634083031338336, 0.13184806808657035, 0.20953793480359315, 1.2307870272997168],
        },
        network: Network { n_in: 5, hidden: 10, n_out: 4, linear: true, weights: DVector::from_column_slice(&WEIGHTS) },
        increment: false,
    }
}

/// 0.5 V of pseudo-random excitation (a fixed table, so both envs see the same actions).
fn excitation() -> Vec<f64> {
    let mut seed = 12345u64;
    (0..1024)
        .map(|_| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 1.0
        })
        .collect()
}

fn config() -> EnvConfig {
    EnvConfig { controller: Some(GAIN), ..EnvConfig::default() }
}

/// `SurrogateEnvCore::step` with `libm`'s `tanh` (the default) or the portable one.
#[divan::bench(args = [false, true])]
fn surrogate_step(bencher: divan::Bencher, portable_tanh: bool) {
    let surrogate = Surrogate::new(model(), 0.1).unwrap().with_portable_tanh(portable_tanh);
    let mut env = SurrogateEnvCore::new(Arc::new(surrogate), config()).unwrap();
    env.reset(START).unwrap();
    let u = excitation();
    let mut k = 0usize;
    bencher.bench_local(|| {
        k = (k + 1) & 1023;
        let t = env.step(divan::black_box(u[k])).unwrap();
        if t.terminated || t.out_of_domain.is_some() {
            env.reset(START).unwrap();
        }
        t.reward
    });
}

/// `servo_env::EnvCore::step`, the true env (2 RK4 substeps, `libm`'s sine and cosine).
#[divan::bench]
fn plant_step(bencher: divan::Bencher) {
    let mut env = EnvCore::new(Plant::new(Params::PAPER).unwrap(), config()).unwrap();
    env.reset(START).unwrap();
    let u = excitation();
    let mut k = 0usize;
    bencher.bench_local(|| {
        k = (k + 1) & 1023;
        let t = env.step(divan::black_box(u[k])).unwrap();
        if t.terminated {
            env.reset(START).unwrap();
        }
        t.reward
    });
}

/// A reset of the surrogate env (delay lines filled from one state).
#[divan::bench]
fn surrogate_reset(bencher: divan::Bencher) {
    let surrogate = Surrogate::new(model(), 0.1).unwrap();
    let mut env = SurrogateEnvCore::new(Arc::new(surrogate), config()).unwrap();
    bencher.bench_local(|| env.reset(divan::black_box(START)).unwrap());
}
