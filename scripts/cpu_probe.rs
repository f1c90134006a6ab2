//! The arithmetic ceilings of this CPU, for reading the benchmarks in docs/benchmarks.md:
//! how many f64 lane operations per second scalar code and 4-lane (f64x4, AVX) code can issue,
//! how many f64 divisions (the C-IDM's floor: it needs two or three per car), and the f32 FMA
//! peak that bounds the learners' matrix products.
//!
//! Build and run (no dependencies):
//!     rustc -O -C target-cpu=native scripts/cpu_probe.rs -o target/cpu_probe && target/cpu_probe
//!
//! Each loop keeps enough independent dependency chains in registers (written in `asm!`, so the
//! compiler can neither vectorise the scalar loop nor drop work) that it measures issue
//! throughput, not latency.

use std::arch::asm;
use std::time::Instant;

const N: u64 = 50_000_000;

/// 7 chains of vmulsd and 7 of vaddsd: scalar f64 lane operations.
fn scalar_f64() -> f64 {
    let t = Instant::now();
    unsafe {
        asm!(
            "2:",
            "vmulsd xmm0, xmm0, xmm14", "vaddsd xmm7, xmm7, xmm15",
            "vmulsd xmm1, xmm1, xmm14", "vaddsd xmm8, xmm8, xmm15",
            "vmulsd xmm2, xmm2, xmm14", "vaddsd xmm9, xmm9, xmm15",
            "vmulsd xmm3, xmm3, xmm14", "vaddsd xmm10, xmm10, xmm15",
            "vmulsd xmm4, xmm4, xmm14", "vaddsd xmm11, xmm11, xmm15",
            "vmulsd xmm5, xmm5, xmm14", "vaddsd xmm12, xmm12, xmm15",
            "vmulsd xmm6, xmm6, xmm14", "vaddsd xmm13, xmm13, xmm15",
            "dec {n}", "jnz 2b",
            n = inout(reg) N => _,
            out("xmm0") _, out("xmm1") _, out("xmm2") _, out("xmm3") _, out("xmm4") _,
            out("xmm5") _, out("xmm6") _, out("xmm7") _, out("xmm8") _, out("xmm9") _,
            out("xmm10") _, out("xmm11") _, out("xmm12") _, out("xmm13") _,
            out("xmm14") _, out("xmm15") _,
        );
    }
    (N * 14) as f64 / t.elapsed().as_secs_f64()
}

/// The same with vmulpd / vaddpd on 256-bit registers: 4 lanes per instruction.
fn simd_f64x4() -> f64 {
    let t = Instant::now();
    unsafe {
        asm!(
            "2:",
            "vmulpd ymm0, ymm0, ymm14", "vaddpd ymm7, ymm7, ymm15",
            "vmulpd ymm1, ymm1, ymm14", "vaddpd ymm8, ymm8, ymm15",
            "vmulpd ymm2, ymm2, ymm14", "vaddpd ymm9, ymm9, ymm15",
            "vmulpd ymm3, ymm3, ymm14", "vaddpd ymm10, ymm10, ymm15",
            "vmulpd ymm4, ymm4, ymm14", "vaddpd ymm11, ymm11, ymm15",
            "vmulpd ymm5, ymm5, ymm14", "vaddpd ymm12, ymm12, ymm15",
            "vmulpd ymm6, ymm6, ymm14", "vaddpd ymm13, ymm13, ymm15",
            "dec {n}", "jnz 2b",
            n = inout(reg) N => _,
            out("ymm0") _, out("ymm1") _, out("ymm2") _, out("ymm3") _, out("ymm4") _,
            out("ymm5") _, out("ymm6") _, out("ymm7") _, out("ymm8") _, out("ymm9") _,
            out("ymm10") _, out("ymm11") _, out("ymm12") _, out("ymm13") _,
            out("ymm14") _, out("ymm15") _,
        );
    }
    (N * 14 * 4) as f64 / t.elapsed().as_secs_f64()
}

/// 10 chains of vfmadd231ps on 256-bit registers: f32 FLOP/s (2 per lane).
fn fma_f32x8() -> f64 {
    let t = Instant::now();
    unsafe {
        asm!(
            "2:",
            "vfmadd231ps ymm0, ymm14, ymm15", "vfmadd231ps ymm1, ymm14, ymm15",
            "vfmadd231ps ymm2, ymm14, ymm15", "vfmadd231ps ymm3, ymm14, ymm15",
            "vfmadd231ps ymm4, ymm14, ymm15", "vfmadd231ps ymm5, ymm14, ymm15",
            "vfmadd231ps ymm6, ymm14, ymm15", "vfmadd231ps ymm7, ymm14, ymm15",
            "vfmadd231ps ymm8, ymm14, ymm15", "vfmadd231ps ymm9, ymm14, ymm15",
            "dec {n}", "jnz 2b",
            n = inout(reg) N => _,
            out("ymm0") _, out("ymm1") _, out("ymm2") _, out("ymm3") _, out("ymm4") _,
            out("ymm5") _, out("ymm6") _, out("ymm7") _, out("ymm8") _, out("ymm9") _,
            out("ymm14") _, out("ymm15") _,
        );
    }
    (N * 10 * 16) as f64 / t.elapsed().as_secs_f64()
}

/// 8 independent chains of divisions: scalar `vdivsd` (`WIDE` false) or 256-bit `vdivpd`.
/// Dividing by 1.0 keeps the operands normal; division time does not depend on them here.
fn divisions<const WIDE: bool>() -> f64 {
    let n = N / 10;
    let t = Instant::now();
    unsafe {
        if WIDE {
            asm!(
                "vbroadcastsd ymm15, [{one}]",
                "vmovapd ymm0, ymm15", "vmovapd ymm1, ymm15", "vmovapd ymm2, ymm15",
                "vmovapd ymm3, ymm15", "vmovapd ymm4, ymm15", "vmovapd ymm5, ymm15",
                "vmovapd ymm6, ymm15", "vmovapd ymm7, ymm15",
                "2:",
                "vdivpd ymm0, ymm0, ymm15", "vdivpd ymm1, ymm1, ymm15",
                "vdivpd ymm2, ymm2, ymm15", "vdivpd ymm3, ymm3, ymm15",
                "vdivpd ymm4, ymm4, ymm15", "vdivpd ymm5, ymm5, ymm15",
                "vdivpd ymm6, ymm6, ymm15", "vdivpd ymm7, ymm7, ymm15",
                "dec {n}", "jnz 2b",
                one = in(reg) &1.0f64,
                n = inout(reg) n => _,
                out("ymm0") _, out("ymm1") _, out("ymm2") _, out("ymm3") _, out("ymm4") _,
                out("ymm5") _, out("ymm6") _, out("ymm7") _, out("ymm15") _,
            );
        } else {
            asm!(
                "vmovsd xmm15, [{one}]",
                "vmovapd xmm0, xmm15", "vmovapd xmm1, xmm15", "vmovapd xmm2, xmm15",
                "vmovapd xmm3, xmm15", "vmovapd xmm4, xmm15", "vmovapd xmm5, xmm15",
                "vmovapd xmm6, xmm15", "vmovapd xmm7, xmm15",
                "2:",
                "vdivsd xmm0, xmm0, xmm15", "vdivsd xmm1, xmm1, xmm15",
                "vdivsd xmm2, xmm2, xmm15", "vdivsd xmm3, xmm3, xmm15",
                "vdivsd xmm4, xmm4, xmm15", "vdivsd xmm5, xmm5, xmm15",
                "vdivsd xmm6, xmm6, xmm15", "vdivsd xmm7, xmm7, xmm15",
                "dec {n}", "jnz 2b",
                one = in(reg) &1.0f64,
                n = inout(reg) n => _,
                out("xmm0") _, out("xmm1") _, out("xmm2") _, out("xmm3") _, out("xmm4") _,
                out("xmm5") _, out("xmm6") _, out("xmm7") _, out("xmm15") _,
            );
        }
    }
    (n * 8 * if WIDE { 4 } else { 1 }) as f64 / t.elapsed().as_secs_f64()
}

fn main() {
    let (s, v) = (scalar_f64(), simd_f64x4());
    println!("scalar f64 mul/add:   {:6.2} G lane-ops/s", s / 1e9);
    println!("f64x4 (AVX) mul/add:  {:6.2} G lane-ops/s  ({:.2}x scalar)", v / 1e9, v / s);
    let (ds, dv) = (divisions::<false>(), divisions::<true>());
    println!("scalar f64 division:  {:6.3} G lane-ops/s", ds / 1e9);
    println!("f64x4 (AVX) division: {:6.3} G lane-ops/s  ({:.2}x scalar)", dv / 1e9, dv / ds);
    println!("f32x8 FMA peak:       {:6.1} GFLOP/s per core", fma_f32x8() / 1e9);
}
