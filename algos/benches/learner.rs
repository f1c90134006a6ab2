//! Criterion benchmarks of the learner kernels: one DQN update (batch 32, the default
//! 15-64-32-7 network, prioritized replay), a greedy action for one observation, and the
//! forward/backward passes alone; one DRQN update (B = 32 windows, hidden 64) at T = 8 and at the
//! reference's T = 40; with `--features tch` the same DRQN updates and DQN updates for batch
//! 32 / 256 / 4096 and widths 64-32 / 256-256 on libtorch's CPU backend beside the native one.

use coopmerge_algos::backend::{BackendConfig, BackendKind};
use coopmerge_algos::bench::one_update;
use coopmerge_algos::dqn::{Dqn, DqnConfig};
use coopmerge_algos::drqn::{Drqn, DrqnConfig};
use coopmerge_algos::env::EnvBatch;
use coopmerge_algos::learner::Learner;
use coopmerge_algos::qnet::{QNet, QNetConfig, Workspace};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::{RngExt, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::hint::black_box;
use std::time::Duration;

fn filled_dqn() -> Dqn {
    coopmerge_algos::bench::filled_dqn(DqnConfig {
        buffer_size: 10_000,
        ..DqnConfig::default()
    })
    .expect("native backend")
}

fn update(c: &mut Criterion) {
    let mut g = c.benchmark_group("dqn");
    g.measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    let mut dqn = filled_dqn();
    let mut out = EnvBatch::new(1, 15);
    let obs = vec![0.1f32; 15];
    g.throughput(Throughput::Elements(1));
    g.bench_function("update_batch32", |b| {
        // One more transition makes exactly one update due.
        b.iter(|| black_box(one_update(&mut dqn, &out, &obs)))
    });
    out.obs.fill(0.0);
    let mut a = [0u8];
    g.bench_function("greedy_action_batch1", |b| {
        b.iter(|| dqn.act(black_box(&obs), 1, false, &mut a))
    });
    g.finish();
}

fn passes(c: &mut Criterion) {
    let mut g = c.benchmark_group("qnet");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500));
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
    let net = QNet::new(&[15, 64, 32, 7], &mut rng);
    let x: Vec<f32> = (0..32 * 15).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut ws = Workspace::default();
    let mut grad = vec![0.0; net.params.len()];
    let d_out = vec![0.01f32; 32 * 7];
    g.bench_function("forward_batch32", |b| {
        b.iter(|| net.forward(black_box(&x), 32, &mut ws))
    });
    g.bench_function("backward_batch32", |b| {
        b.iter(|| {
            net.forward(&x, 32, &mut ws);
            net.backward(black_box(&d_out), 32, &mut ws, &mut grad)
        })
    });
    // The same batch-32 forward as three faer products (row-major views), for the choice
    // between faer and the hand-written loops at these sizes.
    let mut outs: Vec<Vec<f32>> = net.sizes.iter().map(|&s| vec![0.0; 32 * s]).collect();
    g.bench_function("forward_batch32_faer", |b| {
        b.iter(|| {
            outs[0].copy_from_slice(&x);
            for l in 0..net.n_layers() {
                let (inp, out) = (net.sizes[l], net.sizes[l + 1]);
                let (w, bias) = net.layer(l);
                let (head, tail) = outs.split_at_mut(l + 1);
                let (xin, z) = (&head[l], &mut tail[0]);
                faer::linalg::matmul::matmul(
                    faer::MatMut::from_row_major_slice_mut(z, 32, out),
                    faer::Accum::Replace,
                    faer::MatRef::from_row_major_slice(xin, 32, inp),
                    faer::MatRef::from_row_major_slice(w, inp, out),
                    1.0f32,
                    faer::Par::Seq,
                );
                let last = l + 1 == net.n_layers();
                for row in z.chunks_exact_mut(out) {
                    for (v, &bb) in row.iter_mut().zip(bias) {
                        *v += bb;
                        if !last {
                            *v = v.max(0.0);
                        }
                    }
                }
            }
            black_box(&outs);
        })
    });
    g.finish();
}

fn filled_drqn(trace_length: usize, threads: usize, backend: &BackendConfig) -> Drqn {
    coopmerge_algos::bench::filled_drqn(DrqnConfig {
        trace_length,
        threads,
        backend: backend.clone(),
        ..DrqnConfig::default()
    })
    .expect("backend available")
}

/// The backends this build has: native, and libtorch on the CPU with `--features tch`.
fn backends() -> Vec<(&'static str, BackendConfig)> {
    let mut v = vec![("native", BackendConfig::default())];
    if cfg!(feature = "tch") {
        v.push((
            "tch_cpu",
            BackendConfig {
                kind: BackendKind::Tch,
                ..BackendConfig::default()
            },
        ));
    }
    v
}

/// One DQN update (uniform replay, so only the networks differ) for batch 32, 256, 4096 and
/// hidden widths 64-32 and 256-256, on each backend.
fn backend_update(c: &mut Criterion) {
    let mut g = c.benchmark_group("dqn_backend");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(300))
        .sample_size(20);
    g.throughput(Throughput::Elements(1));
    for (name, backend) in backends() {
        for widths in [[64, 32], [256, 256]] {
            for batch in [32, 256, 4096] {
                let mut dqn = coopmerge_algos::bench::filled_dqn(DqnConfig {
                    net: QNetConfig {
                        sizes: vec![15, widths[0], widths[1], 7],
                        ..QNetConfig::default()
                    },
                    batch_size: batch,
                    prioritized_replay: false,
                    backend: backend.clone(),
                    ..DqnConfig::default()
                })
                .expect("backend available");
                let out = EnvBatch::new(1, 15);
                let obs = vec![0.1f32; 15];
                g.bench_function(
                    format!("{name}_update_b{batch}_w{}-{}", widths[0], widths[1]),
                    |b| b.iter(|| black_box(one_update(&mut dqn, &out, &obs))),
                );
            }
        }
    }
    g.finish();
}

fn drqn_update(c: &mut Criterion) {
    let mut g = c.benchmark_group("drqn");
    g.measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    g.throughput(Throughput::Elements(1));
    for (name, backend) in backends() {
        for (t, threads) in [(8, 1), (40, 1), (8, 2), (40, 2)] {
            if name != "native" && threads > 1 {
                continue; // libtorch's own thread pool, not ours
            }
            let mut drqn = filled_drqn(t, threads, &backend);
            let mut out = EnvBatch::new(1, 15);
            out.obs.fill(0.1);
            let obs = vec![0.1f32; 15];
            let label = if name == "native" {
                format!("update_b32_t{t}_h64_threads{threads}")
            } else {
                format!("{name}_update_b32_t{t}_h64")
            };
            g.bench_function(label, |b| {
                b.iter(|| black_box(one_update(&mut drqn, &out, &obs)))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, update, passes, drqn_update, backend_update);
criterion_main!(benches);
