//! The machine's measured FMA peak: what one core does per CPU-second when it runs nothing but
//! independent fused multiply-adds on the widest vectors it has (AVX-512, else AVX2 + FMA), the
//! ceiling against which an update's GFLOP per CPU-second ([`cde_agents::update_flops`]) is read.
//!
//! Twelve accumulators hide the FMA latency (4 cycles on current x86 cores, two FMA ports: 8 in
//! flight); the loop has no loads, so it measures the FMA units and the clock the core actually
//! runs at, not memory. Timed on the thread's own CPU clock, it holds on a loaded machine as long
//! as the core keeps its frequency.

use std::time::Duration;

use crate::thread_cpu_time;

/// FMAs per accumulator per call of the kernel.
const ROUNDS: usize = 100_000_000;

/// One core's FLOPs per CPU-second (an FMA counts 2) and the instruction set it used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FmaPeak {
    /// GFLOP per CPU-second of one thread.
    pub gflop_per_cpu_s: f64,
    /// `avx512f`, `avx2+fma`, or `scalar` where neither exists (then the figure is no peak).
    pub isa: &'static str,
}

/// Runs the FMA loop on the calling thread and returns its rate (about 0.1 to 0.5 CPU-s).
pub fn fma_peak() -> FmaPeak {
    let start = thread_cpu_time();
    let (flops, isa, checksum) = kernel();
    let elapsed = thread_cpu_time().saturating_sub(start).max(Duration::from_nanos(1));
    std::hint::black_box(checksum);
    FmaPeak { gflop_per_cpu_s: flops as f64 / elapsed.as_secs_f64() / 1e9, isa }
}

/// The loop on the widest vectors present: `(FLOPs done, instruction set, a result to keep)`.
fn kernel() -> (u64, &'static str, f32) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked above).
            let sum = unsafe { x86::fma_avx512() };
            return ((ROUNDS * 12 * 16 * 2) as u64, "avx512f", sum);
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            let sum = unsafe { x86::fma_avx2() };
            return ((ROUNDS * 12 * 8 * 2) as u64, "avx2+fma", sum);
        }
    }
    let mut acc = [0f32; 12];
    for _ in 0..ROUNDS / 16 {
        for a in &mut acc {
            *a = a.mul_add(0.999_9, 1e-4);
        }
    }
    ((ROUNDS / 16 * 12 * 2) as u64, "scalar", acc.iter().sum())
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::ROUNDS;

    /// `a = a * x + y` on 12 independent registers of 8 floats.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn fma_avx2() -> f32 {
        let (x, y) = (_mm256_set1_ps(0.999_9), _mm256_set1_ps(1e-4));
        let mut acc = [_mm256_setzero_ps(); 12];
        for _ in 0..ROUNDS {
            for a in &mut acc {
                *a = _mm256_fmadd_ps(*a, x, y);
            }
        }
        let mut lanes = [0f32; 8];
        let sum = acc.iter().fold(_mm256_setzero_ps(), |s, &a| _mm256_add_ps(s, a));
        // SAFETY: `lanes` holds 8 floats.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), sum) };
        lanes.iter().sum()
    }

    /// The same on 12 registers of 16 floats.
    #[target_feature(enable = "avx512f")]
    pub(super) fn fma_avx512() -> f32 {
        let (x, y) = (_mm512_set1_ps(0.999_9), _mm512_set1_ps(1e-4));
        let mut acc = [_mm512_setzero_ps(); 12];
        for _ in 0..ROUNDS {
            for a in &mut acc {
                *a = _mm512_fmadd_ps(*a, x, y);
            }
        }
        _mm512_reduce_add_ps(acc.iter().fold(_mm512_setzero_ps(), |s, &a| _mm512_add_ps(s, a)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The loop runs and gives a positive rate (its size is not asserted: speed never is).
    #[test]
    fn fma_peak_is_measured() {
        let peak = fma_peak();
        assert!(peak.gflop_per_cpu_s > 0.0 && peak.gflop_per_cpu_s.is_finite(), "{peak:?}");
    }
}
