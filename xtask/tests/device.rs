//! The GPU window's tooling, run here on lavapipe so it cannot rot: the bundle (its size, its
//! binary), the device script end to end at tiny sizes, and the software-adapter check.

use std::path::Path;
use std::process::Command;

fn xtask() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_xtask"));
    command.env("RUST_LOG", "warn");
    command
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `xtask bundle` fits the device call's 64 MiB with room for the working tree, its binary runs
/// from the bundle, and `run.sh` in it runs the whole device check (benchmarks on wgpu and flex,
/// a training run stopped cleanly, figures) into at most 8 files, as a lent machine returns them.
#[test]
fn the_bundle_runs_the_device_check_end_to_end_on_lavapipe() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = dir.path().join("bundle");
    let peers = dir.path().join("no-peers");
    let output = xtask().args(["bundle", "--out"]).arg(&bundle).arg("--peers").arg(&peers).output().unwrap();
    assert!(output.status.success(), "bundle failed: {}", String::from_utf8_lossy(&output.stderr));
    let bytes: u64 = std::fs::read_dir(&bundle).unwrap().map(|e| e.unwrap().metadata().unwrap().len()).sum();
    assert!(bytes < 48 << 20, "the bundle is {bytes} bytes");
    assert!(bundle.join("xtask.gz").is_file() && bundle.join("run.sh").is_file());

    // The binary, unpacked as run.sh does, answers --help.
    let unpacked = dir.path().join("xtask");
    let gz = std::fs::File::open(bundle.join("xtask.gz")).unwrap();
    let status = Command::new("gzip").arg("-dc").stdin(gz).stdout(std::fs::File::create(&unpacked).unwrap()).status().unwrap();
    assert!(status.success());
    std::fs::set_permissions(&unpacked, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let help = Command::new(&unpacked).arg("--help").output().unwrap();
    assert!(help.status.success() && String::from_utf8_lossy(&help.stdout).contains("device-check"));

    let out = dir.path().join("out");
    let run_dir = dir.path().join("run");
    let output = Command::new("bash")
        .arg(bundle.join("run.sh"))
        .args(["--tiny", "--expect-software", "--budget-s", "600", "--out"])
        .arg(&out)
        .arg("--run-dir")
        .arg(&run_dir)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(output.status.success(), "run.sh failed: {}", String::from_utf8_lossy(&output.stderr));

    let files: Vec<_> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(files.len() <= 8, "a device call brings back at most 8 files: {files:?}");
    for name in ["summary.json", "bench.jsonl", "torch.jsonl", "train.csv", "eval.csv"] {
        assert!(files.iter().any(|f| f == name), "{name} missing from {files:?}");
    }
    assert!(files.iter().any(|f| f.ends_with(".png")), "no figure in {files:?}");
    let summary = json(&out.join("summary.json"));
    let bench = summary["bench"].as_array().unwrap();
    for (case, device) in [("update", "wgpu"), ("env", "render"), ("update", "flex"), ("act", "flex")] {
        let line = bench.iter().find(|l| l["case"] == case && l["device"] == device).unwrap_or_else(|| panic!("no {case} on {device}"));
        assert!(line["ms_per_iter"].as_f64().unwrap() > 0.0, "{line}");
    }
    assert!(summary["adapter"].as_str().unwrap().contains("llvmpipe"), "{}", summary["adapter"]);
    assert_eq!(summary["train"]["global_step"], 60, "the tiny run finishes: {}", summary["train"]);
    assert!(summary["goals"]["cde_update_ms"].as_f64().is_some());
    assert!(summary["torch"][0]["skipped"].is_string(), "no peers script given: {}", summary["torch"]);
}

/// Where a GPU is expected and wgpu sees only lavapipe, the check fails at once and says why.
#[test]
fn a_software_adapter_fails_require_gpu_with_the_reason() {
    let output = xtask().args(["bench", "--device", "wgpu", "--require-gpu", "--cases", "env", "--iters", "1"]).output().unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("software adapter") && stderr.contains("llvmpipe") && stderr.contains("VK_DRIVER_FILES"), "{stderr}");
}

/// `xtask bench` prints one JSON line per case with the timing fields the device check reads.
#[test]
fn bench_prints_a_json_line_per_case() {
    let output = xtask()
        .args(["bench", "--device", "flex", "--batch", "2", "--method", "rgb", "--cases", "update,act,encoder", "--iters", "1", "--warmup", "0", "--threads", "2"])
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let lines: Vec<serde_json::Value> =
        String::from_utf8_lossy(&output.stdout).lines().map(|l| serde_json::from_str(l).expect("a JSON line")).collect();
    let cases: Vec<&str> = lines.iter().map(|l| l["case"].as_str().unwrap()).collect();
    assert_eq!(cases, ["update", "act", "encoder_forward", "encoder_forward_backward"]);
    for line in &lines {
        assert_eq!((line["device"].as_str(), line["threads"].as_u64(), line["iters"].as_u64()), (Some("flex"), Some(2), Some(1)), "{line}");
        assert!(line["ms_per_iter"].as_f64().unwrap() > 0.0 && line["cpu_s_per_iter"].as_f64().unwrap() > 0.0, "{line}");
    }
}
