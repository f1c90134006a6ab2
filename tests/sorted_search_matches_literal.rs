//! The scalar engine's O(n) leader and neighbour searches over the cars sorted by position give
//! bit for bit the results of the spec's literal O(n²) scans (spec 5.2, 6.1), including every
//! tie rule: equal positions, distinct positions whose rounded distances tie, the ego winning
//! ties, cars at the ring's ends.

use coopmerge::model::cidm::{
    cidm_accelerations, cidm_accelerations_sorted, sort_by_position, Cars, EgoView,
};
use coopmerge::model::config::NegativeGap;
use coopmerge::model::geometry::Lane;
use coopmerge::model::observation::{neighbours, neighbours_sorted};
use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use ties::{positions, PROPTEST_SEED};

mod ties;

fn ego() -> impl Strategy<Value = EgoView> {
    prop_oneof![
        Just(EgoView::Absent),
        (0.0..49.99f64, 0.0..8.0f64).prop_map(|(s, v)| EgoView::Merge { s, v }),
        (
            prop::sample::select(vec![0.0, 2.5, 50.0, 100.0, 120.0, 147.9]),
            0.0..8.0f64
        )
            .prop_map(|(s, v)| EgoView::Main { s, v }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { rng_seed: RngSeed::Fixed(PROPTEST_SEED), ..ProptestConfig::with_cases(3000) })]

    #[test]
    fn sorted_cidm_equals_literal(s in positions(16), ego in ego(), seed in any::<u64>(), brake in any::<bool>()) {
        let n = s.len();
        let v: Vec<f64> = (0..n).map(|k| ((seed >> (k % 60)) & 7) as f64 * 0.75).collect();
        let c: Vec<f64> = (0..n).map(|k| ((seed >> ((k + 3) % 60)) & 1) as f64).collect();
        let vd: Vec<f64> = (0..n).map(|k| 4.0 + ((seed >> ((k + 7) % 60)) % 3) as f64).collect();
        let neg = if brake { NegativeGap::Brake } else { NegativeGap::Formula };
        let mut order: Vec<u8> = (0..n as u8).rev().collect();
        sort_by_position(&s, &mut order);
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        cidm_accelerations(ego, Cars::new(&s, &v, &c, &vd), neg, &mut a);
        cidm_accelerations_sorted(ego, Cars::new(&s, &v, &c, &vd), &order, neg, &mut b);
        let (ab, bb): (Vec<u64>, Vec<u64>) = (a.iter().map(|x| x.to_bits()).collect(), b.iter().map(|x| x.to_bits()).collect());
        prop_assert_eq!(ab, bb);
    }

    /// Whatever permutation `order` starts from (sorted, a wrap's rotation of the sorted
    /// order, or shuffled), the result is the order by (s, index).
    #[test]
    fn sort_gives_the_order_by_position_then_index(s in positions(16), start in 0usize..3, shift in 0usize..16, seed in any::<u64>()) {
        let n = s.len();
        let mut want: Vec<u8> = (0..n as u8).collect();
        want.sort_by(|&a, &b| s[a as usize].total_cmp(&s[b as usize]).then(a.cmp(&b)));
        let mut order = want.clone();
        match start {
            0 => {}
            1 if n > 0 => order.rotate_left(shift % n),
            _ => {
                for k in (1..n).rev() {
                    order.swap(k, (seed.rotate_left(k as u32) % (k as u64 + 1)) as usize);
                }
            }
        }
        sort_by_position(&s, &mut order);
        prop_assert_eq!(order, want);
    }

    #[test]
    fn sorted_neighbours_equal_literal(s in positions(16), lane in prop::bool::ANY, ego_s in prop::sample::select(vec![0.0f64, 10.0, 38.0, 49.0, 96.0, 100.0, 100.0 + 1e-13, 130.0])) {
        let lane = if lane { Lane::Main } else { Lane::Merge };
        let ego_s = if lane == Lane::Merge { ego_s.min(49.0) } else { ego_s };
        let mut order: Vec<u8> = (0..s.len() as u8).collect();
        sort_by_position(&s, &mut order);
        prop_assert_eq!(neighbours(lane, ego_s, &s), neighbours_sorted(lane, ego_s, &s, &order));
    }
}

#[test]
fn sort_takes_a_wrap_as_a_rotation() {
    // Cars 3 and 1 wrapped to s = 0 (they were the front-most): one descent, and the last key
    // below the first.
    let s = [20.0, 0.0, 50.0, 0.5];
    let mut order = [0u8, 2, 1, 3];
    sort_by_position(&s, &mut order);
    assert_eq!(order, [1, 3, 0, 2]);
    // Equal keys across the cut are not a strict rotation: the index breaks the tie.
    let s = [0.0, 7.0, 0.0];
    let mut order = [2u8, 1, 0];
    sort_by_position(&s, &mut order);
    assert_eq!(order, [0, 2, 1]);
}

#[test]
fn sort_orders_by_position_then_index() {
    let s = [5.0, 1.0, 5.0, 0.0];
    let mut order = [3u8, 2, 1, 0];
    sort_by_position(&s, &mut order);
    assert_eq!(order, [3, 1, 0, 2]);
}
