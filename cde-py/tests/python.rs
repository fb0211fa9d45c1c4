//! The Python suite as part of `cargo test --workspace --release`: runs `scripts/test-python.sh`,
//! which builds the `cde_rs` wheel with maturin (in the workspace's target dir, reusing its
//! dependencies), installs it in a
//! venv and runs pytest on `cde-py/tests` (Gymnasium's `check_env` on every task, determinism,
//! scripted solves, masks, the vector env against single envs).
//!
//! Where `python3` or its `venv` module is missing it fails, naming the package to install
//! (Debian: `apt-get install python3-venv`), unless `CDE_TESTS_WITHOUT_PYTHON=1` says Python is
//! knowingly absent; then it prints that it skipped. Any failure of the script fails the test.

use std::path::Path;
use std::process::Command;

#[test]
fn python_suite_passes() {
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let missing = match Command::new(&python).args(["-c", "import ensurepip, venv"]).output() {
        Err(err) => Some(format!("the Python suite needs {python} ({err}); install python3 >= 3.10 and python3-venv")),
        Ok(out) if !out.status.success() => Some(format!(
            "{python} has no working venv module ({}); on Debian/Ubuntu: apt-get install python3-venv",
            String::from_utf8_lossy(&out.stderr).trim()
        )),
        Ok(_) => None,
    };
    if let Some(missing) = missing {
        if std::env::var("CDE_TESTS_WITHOUT_PYTHON").as_deref() == Ok("1") {
            println!("SKIPPED (CDE_TESTS_WITHOUT_PYTHON=1): {missing}");
            return;
        }
        panic!("{missing}; or set CDE_TESTS_WITHOUT_PYTHON=1 to skip the Python suite knowingly");
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/test-python.sh");
    let out = Command::new("bash")
        .arg(&script)
        .output()
        .expect("bash runs scripts/test-python.sh");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{} failed ({}):\n--- stdout\n{stdout}\n--- stderr\n{stderr}",
        script.display(),
        out.status
    );
    println!("{stdout}");
}
