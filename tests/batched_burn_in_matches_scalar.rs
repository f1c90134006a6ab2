//! The batch engine burns in its new episodes four lanes at a time in one SIMD chunk
//! (`Chunk::burn_in_step`), whatever envs they belong to, and a lane takes the next episode as
//! soon as its own burn-in ends; each must come out as the scalar sampler's episode from the
//! same stream, bit for bit (spec 8.1: car count, slots, speeds, drivers, then 10 to 20 burn-in
//! steps of the cars alone, the ego at the ramp start).

use coopmerge::engine::batch::Chunk;
use coopmerge::engine::simd::LANES;
use coopmerge::model::config::{Cooperation, NegativeGap, ScenarioConfig};
use coopmerge::model::scenario::Scenario;
use coopmerge::rng::{stream, Domain};

/// Burn in `episodes` episodes (streams `first..first + episodes` of `seed`) through `lanes`
/// lanes of one chunk as the env does, each lane taking the next episode as soon as its own
/// burn-in ends, and compare each with `Scenario::sample` from the same stream.
fn check(cfg: &ScenarioConfig, seed: u64, first: u64, episodes: usize, lanes: usize) {
    let mut chunk = Chunk::default();
    // Per lane: (episode, burn-in steps left), None when free.
    let mut busy: [Option<(usize, u32)>; LANES] = [None; LANES];
    let mut burned = vec![None; episodes];
    let mut next = 0;
    let mut report = |chunk: &Chunk, l: usize, e: usize| {
        assert!(burned[e].is_none(), "episode {e} reported twice");
        burned[e] = Some(chunk.read_lane(l));
    };
    loop {
        for (l, b) in busy.iter_mut().enumerate().take(lanes) {
            while b.is_none() && next < episodes {
                let mut rng = stream(seed, first + next as u64, Domain::Scenario);
                let (sc, n) = Scenario::sample_before_burn_in(cfg, &mut rng);
                chunk.write_lane(l, &sc);
                if n == 0 {
                    report(&chunk, l, next);
                } else {
                    *b = Some((next, n));
                }
                next += 1;
            }
        }
        if busy.iter().all(Option::is_none) {
            break;
        }
        chunk.burn_in_step(cfg, cfg.max_cars);
        for (l, b) in busy.iter_mut().enumerate() {
            if let Some((e, left)) = b {
                *left -= 1;
                if *left == 0 {
                    report(&chunk, l, *e);
                    *b = None;
                }
            }
        }
    }
    for (e, got) in burned.into_iter().enumerate() {
        let mut rng = stream(seed, first + e as u64, Domain::Scenario);
        let expected = Scenario::sample(cfg, &mut rng);
        let got = got.expect("every episode is reported when its burn-in ends");
        assert_eq!(got, expected, "seed {seed}, env {}", first + e as u64);
        // Bits, not only values (PartialEq would let -0.0 pass for 0.0).
        let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let n = expected.n_cars();
        assert_eq!(bits(&got.car_s()[..n]), bits(&expected.car_s()[..n]));
        assert_eq!(bits(&got.car_v[..n]), bits(&expected.car_v[..n]));
        assert_eq!(bits(&got.car_a[..n]), bits(&expected.car_a[..n]));
    }
}

#[test]
fn batched_burn_in_gives_the_scalar_samplers_episodes_in_dense_traffic() {
    let cfg = ScenarioConfig::default();
    for seed in 0..150 {
        check(&cfg, seed, 12 * seed, 3 * LANES, LANES);
    }
}

#[test]
fn batched_burn_in_gives_the_scalar_samplers_episodes_in_mixed_traffic_and_other_options() {
    let mixed = ScenarioConfig {
        min_cars: 5,
        max_cars: 12,
        ..Default::default()
    };
    let long = ScenarioConfig {
        burn_in_min: 0,
        burn_in_max: 60,
        cooperation: Cooperation::Uniform,
        idm_negative_gap: NegativeGap::Brake,
        ..Default::default()
    };
    // Car counts from 1 (the single-car ring) to 14, with stops and passes.
    let sparse = ScenarioConfig {
        min_cars: 1,
        max_cars: 14,
        initial_speed_std: 3.0,
        ..Default::default()
    };
    for seed in 0..100 {
        check(&mixed, seed, 21 * seed, 3 * LANES, LANES);
        check(&long, seed, 9 * seed, 3 * LANES, LANES);
        check(&sparse, seed, 15 * seed, 3 * LANES, LANES);
    }
}

#[test]
fn a_part_filled_chunk_burns_in_its_lanes_alone() {
    // At the end of a run the env's last episodes burn in with the other lanes free (holding
    // stale scenes that keep stepping); here only 1 to 3 lanes ever take episodes.
    let cfg = ScenarioConfig::default();
    for lanes in 1..LANES {
        for seed in 0..30 {
            check(&cfg, seed, 11 * seed, 2 * lanes + 1, lanes);
        }
    }
}
