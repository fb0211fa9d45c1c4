//! Criterion benchmarks of CDE-rs (`benches/`): replay sampling, rendering, env steps, the
//! encoder, the intrinsic rewards and full agent updates. This library holds what the benchmarks
//! share: the clock, the device choice, the allocator, and the timed [`cases`] that both the
//! criterion benches and `cargo xtask bench` (no criterion or cargo needed where it runs) measure.
//!
//! The PyTorch reference the README's speed section compares with reports time per *CPU-second*
//! of the process (all threads), because the project machines are shared and wall-clock time
//! depends on whatever else runs. `CDE_BENCH_CLOCK=cpu` makes the benchmarks that are compared with them (encoder and
//! update) measure the same thing; the default is criterion's wall clock.

pub mod cases;

pub use mimalloc;

/// Makes mimalloc the global allocator of the binary that calls it (once, at the crate root): the
/// allocator `cargo xtask` trains with (see its `main.rs`), since glibc's malloc would unmap and
/// re-fault every tensor above 32 MiB. [`criterion`] also turns mimalloc's purging off, as xtask
/// does. The encoder, update and rewards benchmarks call it; the render, replay and env-step ones
/// keep the system allocator. (A library cannot set the allocator of `xtask`, which links this
/// crate for `xtask bench` and sets its own.)
#[macro_export]
macro_rules! use_mimalloc {
    () => {
        #[global_allocator]
        static ALLOCATOR: $crate::mimalloc::MiMalloc = $crate::mimalloc::MiMalloc;
    };
}

mod clock;
mod peak;

pub use clock::{process_cpu_time, thread_cpu_time};
pub use peak::{FmaPeak, fma_peak};

use std::sync::OnceLock;
use std::time::{Duration, Instant};

use cde_agents::burn::tensor::Device;
use cde_agents::{DeviceKind, burn_device};
use criterion::Criterion;
use criterion::measurement::{Measurement, ValueFormatter, WallTime};

/// What a benchmark's samples measure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Clock {
    /// Elapsed real time (criterion's default).
    Wall,
    /// CPU time of the whole process, all threads (`CLOCK_PROCESS_CPUTIME_ID`).
    ProcessCpu,
}

impl Clock {
    /// `CDE_BENCH_CLOCK`: `wall` (default) or `cpu`.
    ///
    /// # Panics
    /// On any other value, naming the valid ones.
    pub fn from_env() -> Clock {
        match std::env::var("CDE_BENCH_CLOCK").as_deref() {
            Err(_) | Ok("wall") => Clock::Wall,
            Ok("cpu") => Clock::ProcessCpu,
            Ok(other) => panic!("CDE_BENCH_CLOCK is `wall` or `cpu`, not `{other}`"),
        }
    }

    /// A reading of this clock (an offset from an arbitrary origin).
    pub fn now(self) -> Duration {
        match self {
            Clock::Wall => {
                static ORIGIN: OnceLock<Instant> = OnceLock::new();
                ORIGIN.get_or_init(Instant::now).elapsed()
            }
            Clock::ProcessCpu => process_cpu_time(),
        }
    }
}

impl Measurement for Clock {
    type Intermediate = Duration;
    type Value = Duration;

    fn start(&self) -> Duration {
        self.now()
    }

    fn end(&self, start: Duration) -> Duration {
        self.now().saturating_sub(start)
    }

    fn add(&self, a: &Duration, b: &Duration) -> Duration {
        *a + *b
    }

    fn zero(&self) -> Duration {
        Duration::ZERO
    }

    fn to_f64(&self, value: &Duration) -> f64 {
        value.as_nanos() as f64
    }

    fn formatter(&self) -> &dyn ValueFormatter {
        static WALL: WallTime = WallTime;
        WALL.formatter()
    }
}

/// The device the learning benchmarks run on: `CDE_BENCH_DEVICE`, `flex` (default) or `wgpu`.
///
/// # Panics
/// On any other value, or when the device cannot be opened.
pub fn bench_device() -> (DeviceKind, Device) {
    let kind: DeviceKind = std::env::var("CDE_BENCH_DEVICE").unwrap_or_else(|_| "flex".into()).parse().expect("CDE_BENCH_DEVICE is flex or wgpu");
    (kind, burn_device(kind).expect("bench device"))
}

/// Criterion with the clock `CDE_BENCH_CLOCK` names, and mimalloc told to keep freed pages.
pub fn criterion() -> Criterion<Clock> {
    /// `mi_option_purge_delay` in mimalloc.h (libmimalloc-sys is pinned); -1 = never purge.
    const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;
    // SAFETY: setting an option is a plain store that mimalloc reads on its next purge.
    unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, -1) }
    Criterion::default().with_measurement(Clock::from_env())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Burns CPU on its own thread until it is dropped: the neighbour that the test harness's
    /// other tests are, made certain.
    struct Burner {
        stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
        thread: Option<std::thread::JoinHandle<u64>>,
    }

    impl Burner {
        fn start() -> Burner {
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let flag = stop.clone();
            let (started, running) = std::sync::mpsc::channel();
            let thread = std::thread::spawn(move || {
                started.send(()).unwrap();
                let mut x = 0u64;
                while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                    x = x.wrapping_add(std::hint::black_box(1));
                }
                x
            });
            running.recv().unwrap();
            Burner { stop, thread: Some(thread) }
        }
    }

    impl Drop for Burner {
        fn drop(&mut self) {
            self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
            if let Some(thread) = self.thread.take() {
                std::hint::black_box(thread.join().unwrap());
            }
        }
    }

    /// A sleeping thread's own CPU clock stands still however busy its neighbours are, while the
    /// process clock counts their work.
    #[test]
    fn thread_clock_ignores_busy_neighbours() {
        let _burner = Burner::start();
        let (thread, process) = (thread_cpu_time(), process_cpu_time());
        std::thread::sleep(Duration::from_millis(50));
        let slept = thread_cpu_time() - thread;
        assert!(slept < Duration::from_millis(25), "sleeping used {slept:?} of the thread's CPU");
        // The burner ran (on another core, or time-shared with the harness): the process clock moved.
        assert!(process_cpu_time() - process > slept, "the process clock did not count the burning neighbour");
    }

    /// Busy work advances the process CPU clock; sleeping does not. Measured in a process of its
    /// own (this test binary run again with only [`process_clock_in_a_quiet_process`]), because
    /// here the harness's other tests run on other threads of the same process and the process
    /// clock counts their work too.
    #[test]
    fn process_clock_counts_work_not_sleep() {
        let _burner = Burner::start(); // a busy neighbour here must not matter there
        let exe = std::env::current_exe().unwrap();
        let out = std::process::Command::new(exe)
            .args(["--exact", "tests::process_clock_in_a_quiet_process", "--ignored", "--test-threads=1", "--nocapture"])
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
        assert!(stdout.contains("1 passed"), "the child ran no test:\n{stdout}");
    }

    #[test]
    #[ignore = "runs as a child process of process_clock_counts_work_not_sleep (the process clock needs a process with no other tests in it)"]
    fn process_clock_in_a_quiet_process() {
        let start = Clock::ProcessCpu.now();
        std::thread::sleep(Duration::from_millis(50));
        let slept = Clock::ProcessCpu.now() - start;
        assert!(slept < Duration::from_millis(25), "sleeping used {slept:?} of CPU");
        let start = Clock::ProcessCpu.now();
        let mut x = 0u64;
        while Clock::ProcessCpu.now() - start < Duration::from_millis(20) {
            x = x.wrapping_add(std::hint::black_box(1));
        }
        assert!(x > 0);
        let wall = Clock::Wall.now();
        std::thread::sleep(Duration::from_millis(10));
        assert!(Clock::Wall.now() - wall >= Duration::from_millis(10));
    }
}
