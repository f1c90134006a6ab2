//! Criterion benchmarks of the simulator: the batch env step (n_envs 1, 64, 1024, 8192; 1 and 2
//! threads; same-step autoreset with burn-in; and 1024 envs with the belief filter), the C-IDM
//! kernel scalar versus SIMD on the same data (the literal O(n²) search on both sides, and the
//! engines' own searches: the scalar sorted one against the batch engine's road-order one,
//! checked and tie-free, and the tie-free one with the belief updater's model beside it against
//! the two passes it replaces), observation
//! writing scalar versus SIMD, and one scalar scenario step.
//! Throughput is in env steps (or vehicle updates for the kernel), so reports read as rates.

use coopmerge::engine::batch::Chunk;
use coopmerge::engine::simd::{self, EgoX4, F, LANES};
use coopmerge::model::cidm::Cars;
use coopmerge::model::cidm::{cidm_accelerations, cidm_accelerations_sorted, EgoView};
use coopmerge::model::config::{BeliefConfig, ScenarioConfig, MAX_CARS};
use coopmerge::model::scenario::Scenario;
use coopmerge::par::Par;
use coopmerge::rng::{stream, Domain};
use coopmerge::vecenv::{Autoreset, Engine, StepBatch, VecEnv};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rand::RngExt;
use std::hint::black_box;
use std::time::Duration;

fn action_table(n: usize) -> Vec<Vec<u8>> {
    let mut rng = stream(0, 0, Domain::Policy);
    (0..64)
        .map(|_| (0..n).map(|_| rng.random_range(1..=7u8)).collect())
        .collect()
}

fn batch_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("batch_step");
    g.measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    for &n in &[1usize, 64, 1024, 8192] {
        for &threads in &[1usize, 2] {
            bench_env_step(&mut g, "", ScenarioConfig::default(), n, threads);
        }
    }
    // With the belief filter (the paper's binary filter, probability encoding): the updater's
    // model runs beside every chunk step (`Chunk::step_observed`).
    let belief = ScenarioConfig {
        belief: Some(BeliefConfig::default()),
        ..ScenarioConfig::default()
    };
    for &threads in &[1usize, 2] {
        bench_env_step(&mut g, "belief_", belief.clone(), 1024, threads);
    }
    g.finish();
}

/// `{prefix}{threads}t/{n}`: the batch env's step of `n` envs of `cfg` on `threads` threads.
fn bench_env_step(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    prefix: &str,
    cfg: ScenarioConfig,
    n: usize,
    threads: usize,
) {
    let mut env = VecEnv::new(
        cfg,
        n,
        Engine::Batch,
        Autoreset::SameStep,
        Par::threads(threads),
    )
    .unwrap();
    let mut out = StepBatch::new(n);
    env.reset(0, &mut out).unwrap();
    let table = action_table(n);
    let mut k = 0;
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function(BenchmarkId::new(format!("{prefix}{threads}t"), n), |b| {
        b.iter(|| {
            env.step(&table[k % 64], &mut out).unwrap();
            k += 1;
        })
    });
}

fn scalar_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("scalar_step");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    let mut env = VecEnv::new(
        ScenarioConfig::default(),
        1024,
        Engine::Scalar,
        Autoreset::SameStep,
        Par::Seq,
    )
    .unwrap();
    let mut out = StepBatch::new(1024);
    env.reset(0, &mut out).unwrap();
    let table = action_table(1024);
    let mut k = 0;
    g.throughput(Throughput::Elements(1024));
    g.bench_function("vecenv_1024_envs_1t", |b| {
        b.iter(|| {
            env.step(&table[k % 64], &mut out).unwrap();
            k += 1;
        })
    });
    g.finish();
}

/// Four dense scenarios with the ego on the ramp inside the C-IDM's 30 m window.
fn kernel_data() -> ([Scenario; LANES], Chunk) {
    let cfg = ScenarioConfig::default();
    let scs: [Scenario; LANES] = std::array::from_fn(|l| {
        let mut sc = Scenario::sample(&cfg, &mut stream(1, l as u64, Domain::Scenario));
        sc.ego.s = 30.0 + l as f64;
        sc.ego.v = 6.0;
        sc
    });
    let mut chunk = Chunk::default();
    for (l, sc) in scs.iter().enumerate() {
        chunk.write_lane(l, sc);
    }
    (scs, chunk)
}

fn cidm_kernel(c: &mut Criterion) {
    let mut g = c.benchmark_group("cidm_kernel");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(30);
    let (scs, chunk) = kernel_data();
    let n_max = ScenarioConfig::default().max_cars;
    let vehicles: usize = scs.iter().map(|s| s.n_cars()).sum();
    g.throughput(Throughput::Elements(vehicles as u64));
    g.bench_function("scalar", |b| {
        let mut out = [0.0; MAX_CARS];
        b.iter(|| {
            for sc in black_box(&scs) {
                let n = sc.n_cars();
                cidm_accelerations(
                    EgoView::Merge {
                        s: sc.ego.s,
                        v: sc.ego.v,
                    },
                    Cars::new(
                        &sc.car_s()[..n],
                        &sc.car_v[..n],
                        &sc.cooperation[..n],
                        &sc.desired_speed[..n],
                    ),
                    Default::default(),
                    &mut out[..n],
                );
                black_box(&out);
            }
        })
    });
    g.bench_function("simd_f64x4", |b| {
        let mut out = [F::ZERO; MAX_CARS];
        b.iter(|| {
            let ch = black_box(&chunk);
            simd::cidm_accelerations(
                EgoX4 {
                    s: ch.ego_s,
                    v: ch.ego_v,
                    main: ch.ego_main,
                },
                Cars::new(
                    &ch.car_s()[..n_max],
                    &ch.car_v()[..n_max],
                    &ch.cooperation()[..n_max],
                    &ch.desired_speed()[..n_max],
                ),
                Default::default(),
                &mut out[..n_max],
            );
            black_box(&out);
        })
    });
    g.bench_function("scalar_sorted", |b| {
        let mut out = [0.0; MAX_CARS];
        b.iter(|| {
            for sc in black_box(&scs) {
                let n = sc.n_cars();
                cidm_accelerations_sorted(
                    EgoView::Merge {
                        s: sc.ego.s,
                        v: sc.ego.v,
                    },
                    Cars::new(
                        &sc.car_s()[..n],
                        &sc.car_v[..n],
                        &sc.cooperation[..n],
                        &sc.desired_speed[..n],
                    ),
                    &sc.order()[..n],
                    Default::default(),
                    &mut out[..n],
                );
                black_box(&out);
            }
        })
    });
    g.bench_function("simd_f64x4_road_order", |b| {
        let (mut out, mut idm) = ([F::ZERO; MAX_CARS], [F::ZERO; MAX_CARS]);
        b.iter(|| {
            let ch = black_box(&chunk);
            let irregular = simd::cidm_accelerations_road_order::<false>(
                EgoX4 {
                    s: ch.ego_s,
                    v: ch.ego_v,
                    main: ch.ego_main,
                },
                Cars::new(
                    &ch.car_s()[..n_max],
                    &ch.car_v()[..n_max],
                    &ch.cooperation()[..n_max],
                    &ch.desired_speed()[..n_max],
                ),
                Default::default(),
                &mut out[..n_max],
                &mut idm[..n_max],
            );
            assert_eq!(irregular, 0, "the bench scenes have no ties");
            black_box(&out);
        })
    });
    // What a step runs when every lane is tie-free (most steps): no fallback tests.
    assert_eq!(
        simd::road_order_check(chunk.car_s()),
        (0, 0),
        "the bench scenes are tie-free"
    );
    g.bench_function("simd_f64x4_road_order_tie_free", |b| {
        let (mut out, mut idm) = ([F::ZERO; MAX_CARS], [F::ZERO; MAX_CARS]);
        b.iter(|| {
            let ch = black_box(&chunk);
            simd::cidm_accelerations_road_order_tie_free::<false, true>(
                EgoX4 {
                    s: ch.ego_s,
                    v: ch.ego_v,
                    main: ch.ego_main,
                },
                Cars::new(
                    &ch.car_s()[..n_max],
                    &ch.car_v()[..n_max],
                    &ch.cooperation()[..n_max],
                    &ch.desired_speed()[..n_max],
                ),
                Default::default(),
                &mut out[..n_max],
                &mut idm[..n_max],
            );
            black_box(&out);
        })
    });
    // The belief updater's model beside the true cars from one leader search, against what it
    // replaces: the tie-free kernel on the true cars, then on the model's (levels 1, 5 m/s).
    let (ones, fives) = ([F::splat(1.0); MAX_CARS], [F::splat(5.0); MAX_CARS]);
    let ego_of = |ch: &Chunk| EgoX4 {
        s: ch.ego_s,
        v: ch.ego_v,
        main: ch.ego_main,
    };
    // [true cars, the model's C-IDM, the model's IDM]
    let mut outputs = [[F::ZERO; MAX_CARS]; 3];
    g.bench_function("simd_f64x4_road_order_tie_free_true_then_model", |b| {
        b.iter(|| {
            let [out, yes, no] = &mut outputs;
            let ch = black_box(&chunk);
            let (s, v) = (&ch.car_s()[..n_max], &ch.car_v()[..n_max]);
            let (c, d) = (&ch.cooperation()[..n_max], &ch.desired_speed()[..n_max]);
            simd::cidm_accelerations_road_order_tie_free::<false, true>(
                ego_of(ch),
                Cars::new(s, v, c, d),
                Default::default(),
                &mut out[..n_max],
                &mut [],
            );
            simd::cidm_accelerations_road_order_tie_free::<true, true>(
                ego_of(ch),
                Cars::new(s, v, &ones[..n_max], &fives[..n_max]),
                Default::default(),
                &mut yes[..n_max],
                &mut no[..n_max],
            );
            black_box(&outputs);
        })
    });
    g.bench_function("simd_f64x4_road_order_tie_free_and_model", |b| {
        b.iter(|| {
            let [out, yes, no] = &mut outputs;
            let ch = black_box(&chunk);
            let (s, v) = (&ch.car_s()[..n_max], &ch.car_v()[..n_max]);
            let (c, d) = (&ch.cooperation()[..n_max], &ch.desired_speed()[..n_max]);
            simd::cidm_accelerations_road_order_tie_free_and_model(
                ego_of(ch),
                Cars::new(s, v, c, d),
                Default::default(),
                &mut out[..n_max],
                &mut simd::ModelOut {
                    desired_speed: F::splat(5.0),
                    yes: &mut yes[..n_max],
                    no: &mut no[..n_max],
                },
            );
            black_box(&outputs);
        })
    });
    g.finish();
}

fn observation(c: &mut Criterion) {
    let mut g = c.benchmark_group("observe");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(30);
    let (scs, chunk) = kernel_data();
    let n_max = ScenarioConfig::default().max_cars;
    g.throughput(Throughput::Elements(LANES as u64));
    g.bench_function("scalar", |b| {
        let mut out = [0.0f32; 15 * LANES];
        b.iter(|| {
            for (l, sc) in black_box(&scs).iter().enumerate() {
                sc.observe(false, &mut out[l * 15..(l + 1) * 15]);
            }
            black_box(&out);
        })
    });
    g.bench_function("simd_f64x4", |b| {
        let mut out = [0.0f32; 15 * LANES];
        b.iter(|| {
            black_box(&chunk).observe(false, n_max, &mut out);
            black_box(&out);
        })
    });
    g.finish();
}

criterion_group!(benches, cidm_kernel, observation, scalar_step, batch_step);
criterion_main!(benches);
