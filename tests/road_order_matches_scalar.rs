//! The batch engine keeps each lane's cars in road order (slot k + 1 is the car ahead of slot
//! k) and takes every leader from the next slot; it still agrees bit for bit with the scalar
//! engine from any scene: equal positions, rounded-distance ties, a single car, a wrap, and a
//! car passing another (which breaks the road order until the lane is sorted again). Spec 5.2
//! (leaders and the ring rule) and 6.1 (neighbour roles, ties to the lowest index).

use coopmerge::belief::Evidence;
use coopmerge::engine::batch::{BeliefModel, Chunk};
use coopmerge::engine::simd::{road_order_check, LANES};
use coopmerge::model::cidm::Cars;
use coopmerge::model::config::{NegativeGap, ScenarioConfig, MAX_CARS};
use coopmerge::model::geometry::Lane;
use coopmerge::model::observation::{neighbours, OBS_DIM};
use coopmerge::model::scenario::{Ego, Scenario};
use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use ties::{positions, PROPTEST_SEED};

mod ties;

fn ego() -> impl Strategy<Value = Ego> {
    let speed = 0.0..8.0f64;
    prop_oneof![
        (0.0..49.99f64, speed.clone()).prop_map(|(s, v)| Ego {
            lane: Lane::Merge,
            s,
            v,
            a: 0.0
        }),
        (
            prop::sample::select(vec![96.0, 100.0, 110.0, 120.0, 147.9]),
            speed
        )
            .prop_map(|(s, v)| Ego {
                lane: Lane::Main,
                s,
                v,
                a: 0.0
            }),
    ]
}

fn scene() -> impl Strategy<Value = Scenario> {
    (positions(MAX_CARS), ego(), any::<u64>()).prop_map(|(s, ego, seed)| {
        let cars: Vec<(f64, f64, f64, f64)> = s
            .iter()
            .enumerate()
            .map(|(k, &s)| {
                let bits = seed.rotate_left(5 * k as u32);
                (
                    s,
                    (bits & 7) as f64 * 0.9,
                    (bits >> 3 & 1) as f64,
                    4.0 + (bits >> 4) as f64 % 3.0,
                )
            })
            .collect();
        Scenario::with_cars(ego, &cars)
    })
}

/// Each lane's scene as bits (NaN-proof equality).
fn lane_bits(chunk: &Chunk) -> Vec<u64> {
    chunk
        .read_lanes()
        .iter()
        .flat_map(|sc| {
            let n = sc.n_cars();
            let cars = (0..n).flat_map(move |k| {
                [
                    sc.car_s()[k],
                    sc.car_v[k],
                    sc.car_a[k],
                    sc.cooperation[k],
                    sc.desired_speed[k],
                ]
            });
            [sc.ego.s, sc.ego.v, sc.ego.a, sc.t as f64, n as f64]
                .into_iter()
                .chain(cars)
                .map(f64::to_bits)
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The belief evidence as bits (its times to merge are NaN at the merge point at rest).
fn evidence_bits(e: &Evidence) -> Vec<u64> {
    [e.l_yield, e.ttm_b]
        .into_iter()
        .chain(e.l_no)
        .chain(e.ttm_a)
        .map(f64::to_bits)
        .chain(e.differs.map(u64::from))
        .collect()
}

/// Step the four scenes in one chunk and alone in the scalar engine, once per entry of
/// `actions`, comparing state, outcomes, observations, neighbour roles and the belief
/// updater's evidence (`Chunk::step_observed`, which must also move the chunk as `step` does)
/// after every step; returns the chunk.
fn check_chunk_against_scalar(
    mut scs: [Scenario; LANES],
    actions: &[[u8; LANES]],
    cfg: &ScenarioConfig,
) -> Result<Chunk, TestCaseError> {
    let mut chunk = Chunk::default();
    for (l, sc) in scs.iter().enumerate() {
        chunk.write_lane(l, sc);
    }
    let mut model = BeliefModel::default();
    for (step, acts) in actions.iter().enumerate() {
        // The belief updater's step (the model's C-IDM beside the true one) must move the
        // chunk as the plain step does, and its evidence must be the scalar updater's.
        let mut observed = chunk;
        let observed_outcomes = observed
            .step_observed(acts, cfg, MAX_CARS, &mut model)
            .unwrap();
        let outcomes = chunk.step(acts, cfg, MAX_CARS).unwrap();
        prop_assert_eq!(observed_outcomes.each(cfg), outcomes);
        prop_assert_eq!(
            lane_bits(&observed),
            lane_bits(&chunk),
            "observed step {}",
            step
        );
        let evidence = model.evidence(&observed, &chunk.features_raw(false, MAX_CARS));
        let mut obs = [0.0f32; OBS_DIM * LANES];
        let roles = chunk.observe_with_roles(cfg.observe_cooperation, MAX_CARS, &mut obs);
        for l in 0..LANES {
            let prev = scs[l];
            let o = scs[l].step(acts[l], cfg);
            prop_assert_eq!(
                evidence_bits(&evidence[l]),
                evidence_bits(&Evidence::from_transition(&prev, acts[l], &scs[l], cfg)),
                "evidence lane {} step {}",
                l,
                step
            );
            let got = chunk.read_lane(l);
            let sc = &scs[l];
            prop_assert_eq!(got.ego, sc.ego, "lane {} ego at step {}", l, step);
            prop_assert_eq!(got.n_cars(), sc.n_cars());
            for k in 0..sc.n_cars() {
                prop_assert_eq!(
                    got.car_s()[k].to_bits(),
                    sc.car_s()[k].to_bits(),
                    "s of car {} lane {} step {}",
                    k,
                    l,
                    step
                );
                prop_assert_eq!(
                    got.car_v[k].to_bits(),
                    sc.car_v[k].to_bits(),
                    "v of car {} lane {} step {}",
                    k,
                    l,
                    step
                );
                prop_assert_eq!(
                    got.car_a[k].to_bits(),
                    sc.car_a[k].to_bits(),
                    "a of car {} lane {} step {}",
                    k,
                    l,
                    step
                );
            }
            prop_assert_eq!(outcomes[l], o);
            let mut want = [0.0f32; OBS_DIM];
            sc.observe(cfg.observe_cooperation, &mut want);
            let got: Vec<u32> = obs[l * OBS_DIM..(l + 1) * OBS_DIM]
                .iter()
                .map(|x| x.to_bits())
                .collect();
            prop_assert_eq!(
                got,
                want.map(f32::to_bits).to_vec(),
                "obs lane {} step {}",
                l,
                step
            );
            let n = sc.n_cars();
            let want_roles =
                neighbours(sc.ego.lane, sc.ego.s, &sc.car_s()[..n]).map(|r| r.map(|(k, _)| k));
            prop_assert_eq!(roles[l], want_roles, "roles lane {} step {}", l, step);
        }
    }
    Ok(chunk)
}

proptest! {
    #![proptest_config(ProptestConfig { rng_seed: RngSeed::Fixed(PROPTEST_SEED), ..ProptestConfig::with_cases(400) })]

    #[test]
    fn road_order_chunk_steps_like_the_scalar_engine(
        scs in [scene(), scene(), scene(), scene()],
        actions in prop::collection::vec([1u8..=7, 1u8..=7, 1u8..=7, 1u8..=7], 1..12),
        brake in any::<bool>(),
    ) {
        let cfg = ScenarioConfig {
            observe_cooperation: true,
            idm_negative_gap: if brake { NegativeGap::Brake } else { NegativeGap::Formula },
            ..ScenarioConfig::default()
        };
        check_chunk_against_scalar(scs, &actions, &cfg)?;
    }
}

/// Two cars far apart: a lane that needs none of the fallbacks, beside the one under test.
fn quiet(ego: Ego) -> Scenario {
    Scenario::with_cars(ego, &[(20.0, 5.0, 1.0, 5.0), (70.0, 5.0, 0.0, 6.0)])
}

#[test]
fn a_car_passing_another_is_sorted_back_into_road_order() {
    // Car 0 runs into the stopped car 1 from 1 m behind: braking at -2 m/s² it still moves
    // 3.75 m in the step, past car 1, so the slots stop being in road order after the step.
    let ego = Ego {
        lane: Lane::Merge,
        s: 0.0,
        v: 5.0,
        a: 0.0,
    };
    let passing = Scenario::with_cars(
        ego,
        &[
            (10.0, 8.0, 0.0, 5.0),
            (11.0, 0.0, 0.0, 5.0),
            (60.0, 5.0, 1.0, 5.0),
        ],
    );
    let mut alone = passing;
    alone.step(4, &ScenarioConfig::default());
    assert!(
        alone.car_s()[0] > alone.car_s()[1],
        "the scene must make car 0 pass car 1: {:?}",
        alone.car_s()
    );
    let quiet = quiet(ego);
    let cfg = ScenarioConfig::default();
    let chunk =
        check_chunk_against_scalar([passing, quiet, passing, quiet], &[[4; LANES]; 1], &cfg)
            .unwrap();
    // Exactness never rests on the road order (a lane out of it takes the literal search), but
    // speed does: `step` has put car 1 back behind car 0.
    assert_eq!(road_order_check(chunk.car_s()).0, 0);
    assert_eq!(chunk.car_id()[0].to_array()[0], 1.0);
    assert_eq!(chunk.car_id()[1].to_array()[0], 0.0);
    check_chunk_against_scalar([passing, quiet, passing, quiet], &[[4; LANES]; 8], &cfg).unwrap();
}

#[test]
fn distance_ties_go_to_the_lowest_index_whatever_the_slot_order() {
    // Cars 1 and 0 (1 behind 0) both wrap to s = 0 in the first step, so road order keeps car 1
    // in the earlier slot. Both are then the rear_main neighbour at one distance, and spec 6.1
    // gives the role to the lower index, car 0. The slots are still in road order (car 2 is
    // ahead), so only the closeness check tells the search to break the tie by index.
    let ego = Ego {
        lane: Lane::Merge,
        s: 0.0,
        v: 5.0,
        a: 0.0,
    };
    let tie = Scenario::with_cars(
        ego,
        &[
            (147.5, 2.0, 1.0, 5.0),
            (146.0, 8.0, 0.0, 6.0),
            (60.0, 5.0, 1.0, 5.0),
        ],
    );
    let mut after = tie;
    let cfg = ScenarioConfig {
        observe_cooperation: true,
        ..ScenarioConfig::default()
    };
    after.step(4, &cfg);
    assert_eq!(
        (after.car_s()[0], after.car_s()[1]),
        (0.0, 0.0),
        "both cars wrap"
    );
    let n = after.n_cars();
    assert_eq!(
        neighbours(after.ego.lane, after.ego.s, &after.car_s()[..n])[2].map(|r| r.0),
        Some(0)
    );
    let quiet = quiet(ego);
    let chunk =
        check_chunk_against_scalar([tie, quiet, quiet, quiet], &[[4; LANES]; 1], &cfg).unwrap();
    assert_eq!(road_order_check(chunk.car_s()).0, 0);
    check_chunk_against_scalar([tie, quiet, quiet, quiet], &[[4; LANES]; 3], &cfg).unwrap();
}

/// The checked and the tie-free kernels on the chunk's cars with `ego`: the checked kernel's
/// irregular lanes and [checked acceleration, checked IDM, tie-free acceleration, tie-free
/// IDM]. Without `EGO` the tie-free kernel skips the ego's leader tests.
fn both_kernels<const EGO: bool>(
    ego: coopmerge::engine::simd::EgoX4,
    chunk: &Chunk,
    gap: NegativeGap,
) -> (u32, [[coopmerge::engine::simd::F; MAX_CARS]; 4]) {
    use coopmerge::engine::simd::{
        cidm_accelerations_road_order, cidm_accelerations_road_order_tie_free, F,
    };
    let mut out = [[F::ZERO; MAX_CARS]; 4];
    let [a, i, a_tf, i_tf] = &mut out;
    let (s, v, c, d) = (
        chunk.car_s(),
        chunk.car_v(),
        chunk.cooperation(),
        chunk.desired_speed(),
    );
    let irregular = cidm_accelerations_road_order::<true>(ego, Cars::new(s, v, c, d), gap, a, i);
    cidm_accelerations_road_order_tie_free::<true, EGO>(
        ego,
        Cars::new(s, v, c, d),
        gap,
        a_tf,
        i_tf,
    );
    (irregular, out)
}

/// The tie-free kernel that computes the belief updater's model beside the true cars, and the
/// tie-free kernel on the model's cars alone (every level 1, desired speed 5 m/s): [fused true
/// acceleration, fused model acceleration, fused model IDM, the model's acceleration alone, the
/// model's IDM alone].
fn fused_and_model(
    ego: coopmerge::engine::simd::EgoX4,
    chunk: &Chunk,
    gap: NegativeGap,
) -> [[coopmerge::engine::simd::F; MAX_CARS]; 5] {
    use coopmerge::engine::simd::{
        cidm_accelerations_road_order_tie_free, cidm_accelerations_road_order_tie_free_and_model,
        ModelOut, F,
    };
    let mut out = [[F::ZERO; MAX_CARS]; 5];
    let [a, yes, no, a_model, i_model] = &mut out;
    let (s, v, c, d) = (
        chunk.car_s(),
        chunk.car_v(),
        chunk.cooperation(),
        chunk.desired_speed(),
    );
    let mut model = ModelOut {
        desired_speed: F::splat(5.0),
        yes,
        no,
    };
    cidm_accelerations_road_order_tie_free_and_model(
        ego,
        Cars::new(s, v, c, d),
        gap,
        a,
        &mut model,
    );
    let (ones, fives) = ([F::splat(1.0); MAX_CARS], [F::splat(5.0); MAX_CARS]);
    cidm_accelerations_road_order_tie_free::<true, true>(
        ego,
        Cars::new(s, v, &ones, &fives),
        gap,
        a_model,
        i_model,
    );
    out
}

/// An ego's speed, at rest one time in four.
fn ego_speed() -> impl Strategy<Value = f64> {
    prop_oneof![1 => Just(0.0), 3 => 0.0..8.0f64]
}

/// A scene with no two cars within 1e-9 m: n cars spread over [lo, 148) m, the ego on the
/// ramp, on the main lane anywhere, or on the main lane exactly at a car's position (the ring
/// rule's and the ego-leader test's tie with the ego).
fn spread_scene() -> impl Strategy<Value = Scenario> {
    let lo = prop::sample::select(vec![0.0, 96.0, 100.0, 120.0]);
    (
        lo,
        prop::collection::vec(1e-6..1.0f64, 2..=MAX_CARS),
        0.0..1.0f64,
        0u8..3,
        0.0..49.99f64,
        0.0..8.0f64,
        any::<u64>(),
    )
        .prop_map(|(lo, weights, start, ego_kind, ramp_s, ego_v, seed)| {
            // A start in the first 5 % of the road past `lo`, then gaps in proportion to the
            // weights filling at most 90 % of it: the last car stays below 147.99 m. (With the
            // start up to a third of the road in, two cars could meet at the clamp below, and
            // a scene with a tie made the test's first comparison fail.)
            let total: f64 = weights.iter().sum();
            let span = 147.99 - lo;
            let mut s = lo + start * span * 0.05;
            let mut cars = Vec::new();
            for (k, w) in weights.iter().enumerate() {
                let bits = seed.rotate_left(7 * k as u32);
                cars.push((
                    s.min(147.99),
                    (bits & 7) as f64 * 1.1,
                    (bits >> 3 & 1) as f64,
                    4.0 + (bits >> 4) as f64 % 3.0,
                ));
                s += w / total * span * 0.9;
            }
            let pick = (seed % cars.len() as u64) as usize;
            let ego = match ego_kind {
                0 => Ego {
                    lane: Lane::Merge,
                    s: ramp_s,
                    v: ego_v,
                    a: 0.0,
                },
                1 => Ego {
                    lane: Lane::Main,
                    s: 100.0 + ramp_s,
                    v: ego_v,
                    a: 0.0,
                },
                _ => Ego {
                    lane: Lane::Main,
                    s: cars[pick].0.max(100.0),
                    v: ego_v,
                    a: 0.0,
                },
            };
            Scenario::with_cars(ego, &cars)
        })
}

proptest! {
    #![proptest_config(ProptestConfig { rng_seed: RngSeed::Fixed(PROPTEST_SEED), ..ProptestConfig::with_cases(300) })]

    /// The chunk takes the tie-free kernel whenever every lane is tie-free; it must give the
    /// checked kernel's bits (the checked one is the scalar engine's, above), in road order
    /// straight from `write_lane` and after steps that wrap cars around the ring.
    #[test]
    fn the_tie_free_kernel_gives_the_checked_kernels_bits(
        scs in [spread_scene(), spread_scene(), spread_scene(), spread_scene()],
        actions in prop::collection::vec([1u8..=7, 1u8..=7, 1u8..=7, 1u8..=7], 1..40),
        brake in any::<bool>(),
        ramp_s in [0.0..49.99f64, 0.0..49.99f64, 0.0..49.99f64, 0.0..49.99f64],
        ramp_v in [ego_speed(), ego_speed(), ego_speed(), ego_speed()],
    ) {
        use coopmerge::engine::simd::{EgoX4, F};
        let cfg = ScenarioConfig {
            idm_negative_gap: if brake { NegativeGap::Brake } else { NegativeGap::Formula },
            ..ScenarioConfig::default()
        };
        let mut chunk = Chunk::default();
        for (l, sc) in scs.iter().enumerate() {
            chunk.write_lane(l, sc);
        }
        let mut compared = 0;
        for acts in &actions {
            let (broken, close) = road_order_check(chunk.car_s());
            if broken | close == 0 {
                let same = |got: &[F; MAX_CARS], want: &[F; MAX_CARS], what: &str| {
                    for k in 0..MAX_CARS {
                        let present = chunk.car_s()[k].to_array().map(|s| s != f64::INFINITY);
                        for l in (0..LANES).filter(|&l| present[l]) {
                            prop_assert_eq!(
                                got[k].to_array()[l].to_bits(), want[k].to_array()[l].to_bits(),
                                "{} of slot {} lane {}", what, k, l
                            );
                        }
                    }
                    Ok(())
                };
                let gap = cfg.idm_negative_gap;
                let ego = EgoX4 { s: chunk.ego_s, v: chunk.ego_v, main: chunk.ego_main };
                let (irregular, [a, i, a_tf, i_tf]) = both_kernels::<true>(ego, &chunk, gap);
                prop_assert_eq!(irregular, 0, "a tie-free chunk needs no fallback");
                same(&a_tf, &a, "acceleration")?;
                same(&i_tf, &i, "IDM")?;
                // The belief updater's fused kernel: the true cars' bits unchanged, and the
                // model's those of the kernel run on the model's cars.
                let [a_fused, yes, no, a_model, i_model] = fused_and_model(ego, &chunk, gap);
                same(&a_fused, &a, "acceleration beside the model")?;
                same(&yes, &a_model, "the model's acceleration")?;
                same(&no, &i_model, "the model's IDM")?;
                // The burn-in's variant: the same cars with an ego they cannot see (at the
                // ramp start), against the checked kernel given that ego.
                let hidden = EgoX4 { s: F::ZERO, v: chunk.ego_v, main: F::ZERO };
                let (_, [a, i, a_tf, i_tf]) = both_kernels::<false>(hidden, &chunk, gap);
                same(&a_tf, &a, "acceleration without an ego")?;
                same(&i_tf, &i, "IDM without an ego")?;
                // Every lane's ego on the ramp, in the gate or not, moving or at rest
                // (merging, but leading no car): the kernel takes the leaders without the
                // ego's tests, and the IDM alone where no moving ego is in the gate.
                let ramp = EgoX4 { s: F::new(ramp_s), v: F::new(ramp_v), main: F::ZERO };
                let (_, [a, i, a_tf, i_tf]) = both_kernels::<true>(ramp, &chunk, gap);
                same(&a_tf, &a, "acceleration with the egos on the ramp")?;
                same(&i_tf, &i, "IDM with the egos on the ramp")?;
                let [a_fused, yes, no, a_model, i_model] = fused_and_model(ramp, &chunk, gap);
                same(&a_fused, &a, "acceleration beside the model, egos on the ramp")?;
                same(&yes, &a_model, "the model's acceleration, egos on the ramp")?;
                same(&no, &i_model, "the model's IDM, egos on the ramp")?;
                compared += 1;
            }
            chunk.step(acts, &cfg, MAX_CARS).unwrap();
        }
        // Spread cars start tie-free; the first comparison always runs.
        prop_assert!(compared > 0);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { rng_seed: RngSeed::Fixed(PROPTEST_SEED), ..ProptestConfig::with_cases(500) })]

    /// The step's fused move-and-check pass must move the cars as `propagate_cars` does and
    /// report what `road_order_check` finds in the moved positions: lanes of 0 to 14 cars,
    /// ties, wraps and passes (positions from the tie pool, speeds up to 9 m/s).
    #[test]
    fn the_fused_move_and_check_pass_matches_the_two_passes(
        lanes in [positions(MAX_CARS), positions(MAX_CARS), positions(MAX_CARS), positions(MAX_CARS)],
        speeds in prop::collection::vec([0.0..9.0f64, 0.0..9.0f64, 0.0..9.0f64, 0.0..9.0f64], MAX_CARS),
        accs in prop::collection::vec([-2.0..2.0f64, -2.0..2.0f64, -2.0..2.0f64, -2.0..2.0f64], MAX_CARS),
        n in 0..=MAX_CARS,
    ) {
        use coopmerge::engine::simd::{propagate_and_check, propagate_cars, F};
        let mut s = [F::splat(f64::INFINITY); MAX_CARS];
        let mut v = [F::ZERO; MAX_CARS];
        let mut a = [F::ZERO; MAX_CARS];
        let mut acc = [F::ZERO; MAX_CARS];
        for k in 0..MAX_CARS {
            // Lane l holds its first cars in slot order (not sorted: passes too).
            let lane_s: [f64; LANES] =
                std::array::from_fn(|l| lanes[l].get(k).copied().unwrap_or(f64::INFINITY));
            s[k] = F::new(lane_s);
            v[k] = F::new(std::array::from_fn(|l| if lane_s[l] < f64::INFINITY { speeds[k][l] } else { 0.0 }));
            acc[k] = F::new(accs[k]);
        }
        let (mut s2, mut v2, mut a2) = (s, v, a);
        propagate_cars(&mut s[..n], &mut v[..n], &mut a[..n], &acc[..n]);
        let want = road_order_check(&s[..n]);
        let lane_cars = std::array::from_fn(|l| lanes[l].len().min(n) as u8);
        let got =
            propagate_and_check(&mut s2[..n], &mut v2[..n], &mut a2[..n], &acc[..n], lane_cars);
        prop_assert_eq!(got, want);
        let bits = |x: &[F; MAX_CARS]| x.map(|f| f.to_array().map(f64::to_bits));
        prop_assert_eq!(bits(&s2), bits(&s));
        prop_assert_eq!(bits(&v2), bits(&v));
        prop_assert_eq!(bits(&a2), bits(&a));
    }
}
