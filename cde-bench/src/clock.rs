//! The CPU clocks of the benchmarks and `xtask bench` (the library re-exports them).

use std::time::Duration;

/// CPU time consumed by this process so far, all threads, exited ones included
/// (`CLOCK_PROCESS_CPUTIME_ID`, nanosecond resolution on Linux).
///
/// # Panics
/// If the clock cannot be read (it exists on Linux and macOS).
pub fn process_cpu_time() -> Duration {
    read(libc::CLOCK_PROCESS_CPUTIME_ID, "CLOCK_PROCESS_CPUTIME_ID")
}

/// CPU time consumed by the calling thread so far (`CLOCK_THREAD_CPUTIME_ID`): unlike
/// [`process_cpu_time`], it does not move with the work of other threads.
///
/// # Panics
/// If the clock cannot be read (it exists on Linux and macOS).
pub fn thread_cpu_time() -> Duration {
    read(libc::CLOCK_THREAD_CPUTIME_ID, "CLOCK_THREAD_CPUTIME_ID")
}

fn read(clock: libc::clockid_t, name: &str) -> Duration {
    let mut time = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `time` is a valid, writable timespec; both clocks exist on Linux and macOS. A
    // failure leaves it zeroed, which the assertion reports.
    let status = unsafe { libc::clock_gettime(clock, &mut time) };
    assert_eq!(status, 0, "clock_gettime({name}) failed");
    Duration::new(time.tv_sec as u64, time.tv_nsec as u32)
}
