//! The f64x4 twin of the literal C-IDM (`simd::cidm_accelerations_and_idm`, four scenes at
//! once, four cars' leader scans side by side) gives bit for bit the scalar literal's
//! accelerations (`cidm::cidm_accelerations`, spec 5.2-5.4) in every lane, with the tie rules:
//! equal positions, rounded-distance ties, the ego winning ties, the ring's ends.

use coopmerge::engine::simd::{self, EgoX4, F, LANES};
use coopmerge::model::cidm::Cars;
use coopmerge::model::cidm::{cidm_accelerations, EgoView};
use coopmerge::model::config::{NegativeGap, MAX_CARS};
use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use ties::{positions, PROPTEST_SEED};

mod ties;

/// One lane's scene: positions, the ego (on the main lane or the ramp, s, v), a seed for the
/// speeds and drivers.
fn lane() -> impl Strategy<Value = (Vec<f64>, bool, f64, f64, u64)> {
    (
        positions(MAX_CARS - 2),
        any::<bool>(),
        prop::sample::select(vec![0.0, 2.5, 25.0, 38.0, 49.0, 100.0, 120.0, 147.9]),
        0.0..8.0f64,
        any::<u64>(),
    )
}

fn lanes_of(x: impl Fn(usize, usize) -> f64, n_max: usize) -> Vec<F> {
    (0..n_max)
        .map(|k| F::new(std::array::from_fn(|l| x(l, k))))
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { rng_seed: RngSeed::Fixed(PROPTEST_SEED), ..ProptestConfig::with_cases(1500) })]

    #[test]
    fn simd_literal_cidm_equals_scalar_literal(scenes in prop::collection::vec(lane(), LANES), brake in any::<bool>()) {
        let neg = if brake { NegativeGap::Brake } else { NegativeGap::Formula };
        let n_max = scenes.iter().map(|sc| sc.0.len()).max().unwrap_or(0);
        let speed = |l: usize, k: usize| ((scenes[l].4 >> (k % 60)) & 7) as f64 * 0.75;
        let coop = |l: usize, k: usize| ((scenes[l].4 >> ((k + 3) % 60)) & 1) as f64;
        let desired = |l: usize, k: usize| 4.0 + ((scenes[l].4 >> ((k + 7) % 60)) % 3) as f64;
        let present = |l: usize, k: usize| k < scenes[l].0.len();
        // Absent cars sit at s = +inf (the batch engine's layout).
        let s = lanes_of(|l, k| if present(l, k) { scenes[l].0[k] } else { f64::INFINITY }, n_max);
        let v = lanes_of(|l, k| if present(l, k) { speed(l, k) } else { 0.0 }, n_max);
        let c = lanes_of(|l, k| if present(l, k) { coop(l, k) } else { 0.0 }, n_max);
        let vd = lanes_of(|l, k| if present(l, k) { desired(l, k) } else { 0.0 }, n_max);
        let ego_s = |l: usize| if scenes[l].1 { scenes[l].2 } else { scenes[l].2.min(49.0) };
        let ego = EgoX4 {
            s: F::new(std::array::from_fn(ego_s)),
            v: F::new(std::array::from_fn(|l| scenes[l].3)),
            main: F::new(std::array::from_fn(|l| if scenes[l].1 { f64::from_bits(!0) } else { 0.0 })),
        };
        let (mut acc, mut idm) = (vec![F::ZERO; n_max], vec![F::ZERO; n_max]);
        simd::cidm_accelerations_and_idm(ego, Cars::new(&s, &v, &c, &vd), neg, &mut acc, &mut idm);
        for (l, sc) in scenes.iter().enumerate() {
            let n = sc.0.len();
            let view = if sc.1 { EgoView::Main { s: ego_s(l), v: sc.3 } } else { EgoView::Merge { s: ego_s(l), v: sc.3 } };
            let col = |f: &dyn Fn(usize, usize) -> f64| (0..n).map(|k| f(l, k)).collect::<Vec<_>>();
            let (vs, cs, vds) = (col(&speed), col(&coop), col(&desired));
            let mut want = vec![0.0; n];
            cidm_accelerations(view, Cars::new(&sc.0, &vs, &cs, &vds), neg, &mut want);
            // A driver with c = 0 never yields (spec 5.3 notes): its acceleration is the plain IDM.
            let mut want_idm = vec![0.0; n];
            let zeros = vec![0.0; n];
            cidm_accelerations(view, Cars::new(&sc.0, &vs, &zeros, &vds), neg, &mut want_idm);
            for k in 0..n {
                prop_assert_eq!(acc[k].as_array()[l].to_bits(), want[k].to_bits(), "lane {} car {}", l, k);
                prop_assert_eq!(idm[k].as_array()[l].to_bits(), want_idm[k].to_bits(), "lane {} car {}", l, k);
            }
        }
    }
}
