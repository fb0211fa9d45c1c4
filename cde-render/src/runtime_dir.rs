//! Silencing Mesa's Wayland probe on headless machines.
//!
//! When a Vulkan instance is created, Mesa's drivers (lavapipe included) look for a Wayland
//! display, and libwayland prints `error: XDG_RUNTIME_DIR is invalid or not set in the
//! environment.` when that variable is unset, as on a server, in a container or under CI. The
//! message is harmless (rendering is headless and never needs a display), but every command that
//! renders printed it. [`set_runtime_dir_if_unset`] gives the process a private runtime directory
//! instead, in which no Wayland socket exists, so the probe fails quietly.

use std::path::PathBuf;

/// The environment variable libwayland reads.
const VARIABLE: &str = "XDG_RUNTIME_DIR";

/// Points `XDG_RUNTIME_DIR` at a private directory, `{temp}/cde-rs-runtime-{uid}` (mode 0700,
/// created if needed), when it is unset, and returns it; `None` when the variable was set
/// already or nothing was changed.
///
/// Call it first thing in `main`, before any thread starts: changing the environment while
/// another thread reads it is undefined behaviour, so it changes nothing unless the process has a
/// single thread (counted in `/proc/self/task`; on systems without `/proc` it does nothing). It
/// also leaves the variable unset when the directory exists but is not a 0700 directory owned by
/// this user. `xtask`, the examples and the render benchmarks call it.
pub fn set_runtime_dir_if_unset() -> Option<PathBuf> {
    if std::env::var_os(VARIABLE).is_some() {
        return None;
    }
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
        let threads = std::fs::read_dir("/proc/self/task").ok()?.count();
        if threads != 1 {
            return None;
        }
        let uid = std::fs::metadata("/proc/self").ok()?.uid();
        let dir = std::env::temp_dir().join(format!("cde-rs-runtime-{uid}"));
        let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
        let meta = std::fs::symlink_metadata(&dir).ok()?;
        if !meta.is_dir() || meta.uid() != uid || meta.permissions().mode() & 0o777 != 0o700 {
            return None;
        }
        // SAFETY: the process has one thread (checked just above), so nothing reads or writes
        // the environment concurrently.
        unsafe { std::env::set_var(VARIABLE, &dir) };
        Some(dir)
    }
    #[cfg(not(target_os = "linux"))]
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The test harness runs tests on threads, so here the function must refuse to touch the
    /// environment (or find the variable set already).
    #[test]
    fn never_changes_the_environment_of_a_threaded_process() {
        let before = std::env::var_os(VARIABLE);
        let _other = std::thread::spawn(|| std::thread::sleep(std::time::Duration::from_millis(200)));
        assert_eq!(set_runtime_dir_if_unset(), None);
        assert_eq!(std::env::var_os(VARIABLE), before);
    }
}
