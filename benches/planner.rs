//! Criterion benchmark of one MCTS-DPW decision on the merge model (spec 10.2: 100 iterations,
//! depth 40, MCTS (FO) and MCTS (c = 0.5)) from fixed dense-traffic scenes, and of the generative
//! step the planner repeats thousands of times per decision.

use coopmerge::model::config::ScenarioConfig;
use coopmerge::model::scenario::Scenario;
use coopmerge::plan::{Assumption, MergeModel};
use coopmerge::rng::{stream, Domain};
use coopmerge_algos::mcts::{Dpw, DpwConfig, GenerativeModel};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;
use std::time::Duration;

fn scenes(cfg: &ScenarioConfig, n: usize) -> Vec<Scenario> {
    (0..n as u64)
        .map(|e| Scenario::sample(cfg, &mut stream(3, e, Domain::Scenario)))
        .collect()
}

fn decision(c: &mut Criterion) {
    let cfg = ScenarioConfig::default();
    let roots = scenes(&cfg, 16);
    let mut g = c.benchmark_group("mcts");
    g.measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_millis(500))
        .throughput(Throughput::Elements(1));
    for (name, assumption) in [
        ("fo", Assumption::TrueModel),
        (
            "c0.5",
            Assumption::Cooperation {
                level: 0.5,
                true_desired_speed: false,
            },
        ),
    ] {
        let mut planner =
            Dpw::new(MergeModel::new(cfg.clone()), DpwConfig::default()).expect("defaults");
        let mut rng = stream(4, 0, Domain::Policy);
        let models: Vec<Scenario> = roots.iter().map(|s| assumption.model_of(s)).collect();
        let mut k = 0;
        g.bench_function(format!("decision_100it_depth40_{name}"), |b| {
            b.iter(|| {
                k = (k + 1) % models.len();
                black_box(planner.plan(&models[k], &mut rng))
            })
        });
    }
    let model = MergeModel::new(cfg.clone());
    let mut rng = stream(5, 0, Domain::Policy);
    let mut k = 0;
    g.bench_function("model_step", |b| {
        b.iter(|| {
            k = (k + 1) % roots.len();
            black_box(model.step(&roots[k], k % 7, &mut rng))
        })
    });
    g.finish();
}

criterion_group!(benches, decision);
criterion_main!(benches);
