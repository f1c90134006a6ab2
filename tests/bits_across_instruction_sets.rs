//! The simulator's bits do not depend on the instruction set it was compiled for: a pinned
//! digest of a batch-engine rollout (dense and mixed traffic, belief filter on, autoreset) is
//! the same in the project's x86-64-v3 build (AVX2 f64x4 lanes, `vmaxpd`/`vminpd` clamps) and
//! in the SSE2-only x86-64 build that `.ci/run` also tests (two f64x2 halves, select clamps;
//! docs/architecture.md, "Bit for bit"). The learners' matrix products are another matter:
//! faer picks its FMA kernels at run time, so trained weights are reproducible per machine
//! type, not across them.

use coopmerge::model::config::{BeliefMode, ScenarioConfig, Traffic};
use coopmerge::par::Par;
use coopmerge::rng::{stream, Domain};
use coopmerge::vecenv::{Autoreset, Engine, StepBatch, VecEnv};
use rand::RngExt;
use sha2::{Digest, Sha256};

fn rollout_digest(traffic: Traffic, belief: bool) -> String {
    let mut cfg = ScenarioConfig::with_traffic(traffic);
    if belief {
        cfg.belief = Some(BeliefMode::Probability.config());
    }
    let n = 61; // not a multiple of the 4 SIMD lanes
    let mut env = VecEnv::new(cfg, n, Engine::Batch, Autoreset::SameStep, Par::threads(2)).unwrap();
    let mut out = StepBatch::new(n);
    env.reset(2026, &mut out).unwrap();
    let mut rng = stream(7, 0, Domain::Policy);
    let mut h = Sha256::new();
    let mut actions = vec![4u8; n];
    for _ in 0..400 {
        for a in actions.iter_mut() {
            *a = rng.random_range(1..=7u8);
        }
        env.step(&actions, &mut out).unwrap();
        for x in out.obs.iter().chain(&out.final_obs).chain(&out.reward) {
            h.update(x.to_bits().to_le_bytes());
        }
        for &b in out
            .terminated
            .iter()
            .chain(&out.truncated)
            .chain(&out.collision)
        {
            h.update([b as u8]);
        }
    }
    for i in 0..n {
        let sc = env.scenario(i);
        h.update(sc.ego.s.to_bits().to_le_bytes());
        h.update(sc.ego.v.to_bits().to_le_bytes());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn rollout_bits_are_the_pinned_ones_on_every_instruction_set() {
    // Recorded on the x86-64-v3 build (2026-12-20, after the stream rule of rng.rs changed);
    // the SSE2 build must give the same.
    let cases = [
        (
            Traffic::Dense,
            false,
            "8f7ec9f49e9cead97994c832f32ee57382cb7540fed5d721c1219b86d1d5f9b6",
        ),
        (
            Traffic::Mixed,
            true,
            "ffaa0b542d578a922d5086c444ef70cce5ed2eff3fd7721eea7b0544e7f6e6bc",
        ),
    ];
    for (traffic, belief, pinned) in cases {
        assert_eq!(
            rollout_digest(traffic, belief),
            pinned,
            "{traffic:?} traffic, belief {belief}: the rollout's bits changed on this build \
             (avx: {}, fma: {})",
            cfg!(target_feature = "avx"),
            cfg!(target_feature = "fma"),
        );
    }
}

/// `.ci/run` sets COOPMERGE_EXPECT_ISA=sse2 for its x86-64 (v1) build: proof that the run
/// above compiled the non-AVX branches of the SIMD kernels.
#[test]
fn the_build_has_the_instruction_set_ci_asked_for() {
    // black_box: the features are compile-time constants, and the point is which ones.
    let avx = std::hint::black_box(cfg!(target_feature = "avx"));
    let v3 = std::hint::black_box(cfg!(target_feature = "avx2") && cfg!(target_feature = "fma"));
    match std::env::var("COOPMERGE_EXPECT_ISA").as_deref() {
        Ok("sse2") => assert!(!avx, "expected an SSE2-only build"),
        Ok("x86-64-v3") => assert!(v3, "expected an x86-64-v3 build"),
        Ok(other) => panic!("COOPMERGE_EXPECT_ISA={other}: expected sse2 or x86-64-v3"),
        Err(_) => {}
    }
}
