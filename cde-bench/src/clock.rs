//! The one CPU clock of the benchmarks and `xtask bench` (the library re-exports it).

use std::time::Duration;

/// CPU time consumed by this process so far, all threads, exited ones included
/// (`CLOCK_PROCESS_CPUTIME_ID`, nanosecond resolution on Linux).
///
/// # Panics
/// If the clock cannot be read (it exists on Linux and macOS).
pub fn process_cpu_time() -> Duration {
    let mut time = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `time` is a valid, writable timespec; CLOCK_PROCESS_CPUTIME_ID exists on Linux and
    // macOS. A failure leaves it zeroed, which the assertion reports.
    let status = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut time) };
    assert_eq!(status, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID) failed");
    Duration::new(time.tv_sec as u64, time.tv_nsec as u32)
}
