//! Mask sources through the public API: the noise protocol's statistics, the VLM-like presets'
//! error model (their calibration is checked on env rollouts in cde-envs), and the external sidecar
//! protocol with tiny Python sidecars written by the tests (round trip, crash recovery, garbage,
//! hangs).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use cde_core::{
    ExternalConfig, ExternalMaskSource, Image, Mask, MaskSource, SyntheticEpisodes, SyntheticNoise, SyntheticScene,
    TaskSpec, VlmLike, VlmPreset, calibrate_vlm_severity, iou_report, mask_source_from_spec,
};

// --- synthetic noise --------------------------------------------------------------------------

/// z of a two-sided 99.9% normal interval; with n = 7056 * frames pixels, the binomial count is
/// normal to far better than the interval's width.
const Z_99_9: f64 = 3.2905;

#[test]
fn flipped_fraction_lies_in_the_binomial_interval_of_q() {
    let (width, height, frames) = (84u32, 84u32, 60usize);
    let rgb = Image::new(width, height, 3);
    // Half the pixels set, so flips are counted on both kinds.
    let truth = vec![Mask::from_fn(width, height, |x, y| (x + y) % 2 == 0)];
    for q in [0.01, 0.1, 0.25, 0.5, 0.625, 0.75] {
        let mut source = SyntheticNoise::new(q, 42).unwrap();
        let (mut flipped_on, mut flipped_off, mut total) = (0u64, 0u64, 0u64);
        for frame in 0..frames {
            if frame % 20 == 0 {
                source.reset(frame as u64).unwrap();
            }
            let given = source.masks(&rgb, &truth).unwrap().remove(0);
            for y in 0..height {
                for x in 0..width {
                    if given.get(x, y) != truth[0].get(x, y) {
                        if truth[0].get(x, y) { flipped_on += 1 } else { flipped_off += 1 }
                    }
                }
            }
            total += u64::from(width * height);
        }
        let n = total as f64;
        let half_width = Z_99_9 * (q * (1.0 - q) / n).sqrt();
        let fraction = (flipped_on + flipped_off) as f64 / n;
        assert!((fraction - q).abs() <= half_width, "q = {q}: flipped {fraction:.5}, interval ±{half_width:.5}");
        // The same rate on set and unset pixels: the flip does not depend on the mask.
        let (on, off) = (flipped_on as f64 / (n / 2.0), flipped_off as f64 / (n / 2.0));
        let half_width = Z_99_9 * (q * (1.0 - q) / (n / 2.0)).sqrt();
        assert!((on - q).abs() <= half_width && (off - q).abs() <= half_width, "q = {q}: {on:.5} / {off:.5}");
    }
}

#[test]
fn accuracy_and_flip_probability_are_two_names_for_one_setting() {
    let task = TaskSpec::get("lift").unwrap();
    let by_accuracy = mask_source_from_spec("noise:accuracy=0.625", task, 5).unwrap();
    let by_q = mask_source_from_spec("noise:0.375", task, 5).unwrap();
    assert_eq!(by_accuracy.describe(), "noise(q=0.375, accuracy=0.625)");
    assert_eq!(by_q.describe(), by_accuracy.describe());
}

#[test]
fn iid_noise_saturates_a_gate_that_counts_the_noisy_mask() {
    // Binomial(7056, q): at q >= 0.25 about 1764 of 7056 pixels are set even with the object out of
    // view, so p = 1[count >= 20] computed on the noisy mask is always 1.
    // A fast pan carries the knob out of view in many episodes.
    let scene = SyntheticScene { max_pan_px_per_frame: 8.0, ..SyntheticScene::for_task("knob").unwrap() };
    let episodes: Vec<_> = SyntheticEpisodes::new(scene, 30, 12, 3).collect();
    let mut source = SyntheticNoise::new(0.25, 1).unwrap();
    let report = iou_report(&mut source, &episodes).unwrap();
    let concept = &report.concepts[0];
    assert!(concept.visible_frames < concept.frames, "some frames have the knob out of view");
    assert_eq!(concept.given_visible_fraction, 1.0);
    assert!(concept.mean_given_pixels > 1700.0, "{}", concept.mean_given_pixels);
    assert!(concept.mean_iou_visible < 0.05, "a 60-pixel object under 1764 flips: {}", concept.mean_iou_visible);
}

// --- VLM-like presets -------------------------------------------------------------------------

/// Synthetic episodes for the presets' error model: a seed other than `VlmPreset::CALIBRATION_SEED`.
const SYNTHETIC_SEED: u64 = 9001;

/// The presets are fitted on env rollouts and checked against the paper's IoU there (cde-envs'
/// `vlm_presets` test); synthetic scenes give other IoUs at the same severity. Here only what holds
/// on any episodes: each preset is valid and labelled with the paper's value, severity 0 is ground
/// truth, and a harsher severity of its profile never gives a clearly higher IoU.
#[test]
fn every_preset_degrades_ground_truth_more_with_severity() {
    for task in TaskSpec::all() {
        let preset = VlmPreset::for_task(task.id).unwrap();
        assert!(preset.severity > 0.0 && preset.severity <= 1.0, "{preset:?}");
        assert_eq!(Some(preset.paper_iou), cde_core::paper_vlm_iou(task.id));
        let scene = SyntheticScene::for_task(task.id).unwrap();
        let episodes: Vec<_> = SyntheticEpisodes::new(scene, 60, 12, SYNTHETIC_SEED).collect();
        let ious: Vec<f64> = [0.0, 0.5 * preset.severity, preset.severity, 1.0]
            .iter()
            .map(|&severity| {
                let mut source = VlmLike::new(task.id, preset.profile, severity, SYNTHETIC_SEED).unwrap();
                iou_report(&mut source, &episodes).unwrap().mean_iou_visible()
            })
            .collect();
        assert!(ious[0] > 0.999, "{}: severity 0 is ground truth: {ious:?}", task.id);
        assert!(ious.windows(2).all(|w| w[1] <= w[0] + 0.02), "{}: {ious:?}", task.id);
        assert!(ious[3] < ious[0] - 0.05, "{}: severity 1 degrades the masks: {ious:?}", task.id);
    }
}

#[test]
fn the_preset_source_is_reproducible_per_episode_seed() {
    let task = TaskSpec::get("switch").unwrap();
    let episode = SyntheticScene::for_task("switch").unwrap().episode(10, 4);
    let run = |seed: u64| {
        let mut source = mask_source_from_spec("vlm", task, seed).unwrap();
        source.reset(episode.seed).unwrap();
        episode.frames.iter().map(|f| source.masks(&f.rgb, &f.ground_truth).unwrap()).collect::<Vec<_>>()
    };
    assert_eq!(run(1), run(1));
    let differs = (2..8).any(|seed| run(seed) != run(1));
    assert!(differs, "the seed changes the errors");
}

#[test]
fn calibration_fits_a_severity_that_reaches_the_target() {
    let preset = VlmPreset::for_task("switch").unwrap();
    let episodes: Vec<_> = SyntheticEpisodes::new(SyntheticScene::for_task("switch").unwrap(), 60, 8, 11).collect();
    let fit = calibrate_vlm_severity(&preset.profile, 0.5, 0.01, 3, 1, || episodes.iter()).unwrap();
    assert!((fit.mean_iou - 0.5).abs() <= 0.01, "{fit:?}");
    assert!(fit.range.0 > 0.99 && fit.range.1 < 0.5, "{fit:?}");
    // Re-measuring at the fitted severity gives the same number: the fit is a pure function.
    let mut source = VlmLike::new("switch", preset.profile, fit.severity, 3).unwrap();
    assert_eq!(iou_report(&mut source, &episodes).unwrap().mean_iou_visible(), fit.mean_iou);

    let lenient = cde_core::VlmErrorProfile { miss: 0.0, wrong_object: 0.0, oversegment: 0.0, ..preset.profile };
    let err = calibrate_vlm_severity(&lenient, 0.05, 0.01, 3, 1, || episodes.iter()).unwrap_err();
    assert!(err.to_string().contains("outside what this profile reaches"), "{err}");
}

// --- external sidecar -------------------------------------------------------------------------

/// The protocol in Python, shared by the test sidecars; `behave(mode, frame_number, process_frame)`
/// picks what each one does. Modes: echo (mask i = channel i of the image > 127), crash-once,
/// always-crash, garbage, wrong-count, hang, fail, not-a-sidecar.
const SIDECAR: &str = r#"
import struct, sys, time
mode, state = sys.argv[1], sys.argv[2]
inp, out = sys.stdin.buffer, sys.stdout.buffer
def send(tag, payload):
    out.write(tag + struct.pack("<I", len(payload)) + payload); out.flush()
def read(n):
    data = b""
    while len(data) < n:
        chunk = inp.read(n - len(data))
        if not chunk: sys.exit(0)
        data += chunk
    return data
with open(state + ".launches", "a") as f: f.write("launch\n")
if mode == "not-a-sidecar":
    out.write(b"hello world, I am not a sidecar\n"); out.flush(); time.sleep(30); sys.exit(0)
if mode == "always-crash":
    print("boom: model weights not found", file=sys.stderr, flush=True); sys.exit(4)
send(b"HELO", struct.pack("<I", 1))
seen = 0
while True:
    tag, length = read(4), struct.unpack("<I", read(4))[0]
    payload = read(length)
    seed, index, flags, w, h, c, n = struct.unpack_from("<QIIIIII", payload, 0)
    off, names = 32, []
    for _ in range(n):
        (k,) = struct.unpack_from("<I", payload, off); names.append(payload[off+4:off+4+k].decode()); off += 4 + k
    pixels = payload[off:]
    with open(state + ".frames", "a") as f: f.write(f"{seed} {index} {flags} {'|'.join(names)}\n")
    expect_new = index == 0 or seen == 0
    seen += 1
    if mode == "crash-once" and index == 1 and open(state + ".launches").read().count("launch") == 1:
        print("crashing on purpose", file=sys.stderr, flush=True); sys.exit(3)
    if mode == "hang": time.sleep(30)
    if mode == "garbage": out.write(b"this is not a reply\n"); out.flush(); continue
    if mode == "fail": send(b"FAIL", b"model not loaded"); continue
    if bool(flags & 1) != expect_new:
        send(b"FAIL", f"flags {flags} at frame {index} (process frame {seen})".encode()); continue
    masks = [bytes(1 if pixels[p * c + (i % c)] > 127 else 0 for p in range(w * h)) for i in range(n)]
    if mode == "wrong-count": masks.append(masks[0])
    send(b"MASK", struct.pack("<III", len(masks), w, h) + b"".join(masks))
"#;

struct Sidecar {
    _dir: tempfile::TempDir,
    script: PathBuf,
    state: PathBuf,
}

impl Sidecar {
    fn write() -> Sidecar {
        let dir = tempfile::tempdir().unwrap();
        let script = dir.path().join("sidecar.py");
        std::fs::write(&script, SIDECAR).unwrap();
        let state = dir.path().join("state");
        Sidecar { _dir: dir, script, state }
    }

    fn config(&self, mode: &str) -> ExternalConfig {
        let args = vec![self.script.display().to_string(), mode.to_owned(), self.state.display().to_string()];
        ExternalConfig {
            startup_timeout: Duration::from_secs(10),
            frame_timeout: Duration::from_secs(10),
            max_consecutive_failures: 3,
            initial_backoff: Duration::from_millis(10),
            ..ExternalConfig::new("python3", args)
        }
    }

    fn lines(&self, suffix: &str) -> Vec<String> {
        let path = Path::new(&format!("{}.{suffix}", self.state.display())).to_owned();
        std::fs::read_to_string(path).unwrap_or_default().lines().map(str::to_owned).collect()
    }
}

/// A 12x10 frame whose red channel is bright on the left half and green on the top rows.
fn frame() -> (Image, Vec<Mask>, Vec<Mask>) {
    let (w, h) = (12, 10);
    let data = (0..w * h)
        .flat_map(|p| {
            let (x, y) = (p % w, p / w);
            [if x < w / 2 { 200 } else { 10 }, if y < 3 { 220 } else { 30 }, 0]
        })
        .collect();
    let rgb = Image::from_raw(w, h, 3, data).unwrap();
    let expected = vec![Mask::from_fn(w, h, |x, _| x < w / 2), Mask::from_fn(w, h, |_, y| y < 3)];
    let truth = vec![Mask::new(w, h), Mask::new(w, h)];
    (rgb, truth, expected)
}

fn concepts() -> Vec<String> {
    vec!["red thing".to_owned(), "green thing".to_owned()]
}

#[test]
fn external_round_trip_sends_frames_and_concepts_and_reads_masks() {
    let sidecar = Sidecar::write();
    let mut source = ExternalMaskSource::new(sidecar.config("echo"), concepts());
    assert!(source.describe().starts_with("external(python3 "));
    let (rgb, truth, expected) = frame();
    for episode in [5u64, 6] {
        source.reset(episode).unwrap();
        for _ in 0..3 {
            assert_eq!(source.masks(&rgb, &truth).unwrap(), expected);
        }
    }
    assert_eq!(source.restarts(), 0);
    assert_eq!(sidecar.lines("launches").len(), 1, "one process serves every episode");
    let frames = sidecar.lines("frames");
    assert_eq!(frames[0], "5 0 1 red thing|green thing");
    assert_eq!(frames[1], "5 1 0 red thing|green thing");
    assert_eq!(frames[3], "6 0 1 red thing|green thing", "a new episode asks for a new track");
}

#[test]
fn external_source_survives_a_crash_and_restarts_with_a_new_track() {
    let sidecar = Sidecar::write();
    let mut source = ExternalMaskSource::new(sidecar.config("crash-once"), concepts());
    let (rgb, truth, expected) = frame();
    source.reset(1).unwrap();
    for _ in 0..4 {
        // The echo check inside the sidecar fails any frame whose NEW_TRACK flag is wrong.
        assert_eq!(source.masks(&rgb, &truth).unwrap(), expected);
    }
    assert_eq!(source.restarts(), 1);
    assert_eq!(sidecar.lines("launches").len(), 2);
    let frames = sidecar.lines("frames");
    assert_eq!(frames[1], "1 1 0 red thing|green thing", "the frame the first process died on");
    assert_eq!(frames[2], "1 1 1 red thing|green thing", "resent to the new process as a new track");
}

#[test]
fn external_source_gives_up_after_repeated_crashes_with_the_sidecars_stderr() {
    let sidecar = Sidecar::write();
    let mut source = ExternalMaskSource::new(sidecar.config("always-crash"), concepts());
    let (rgb, truth, _) = frame();
    let err = source.masks(&rgb, &truth).unwrap_err().to_string();
    assert!(err.contains("failed 3 times in a row"), "{err}");
    assert!(err.contains("boom: model weights not found"), "{err}");
    assert_eq!(sidecar.lines("launches").len(), 3);
}

#[test]
fn external_source_rejects_garbage_and_wrong_sizes() {
    for (mode, needle) in [("garbage", "malformed reply"), ("wrong-count", "3 masks for 2 concepts")] {
        let sidecar = Sidecar::write();
        let config = ExternalConfig { max_consecutive_failures: 2, ..sidecar.config(mode) };
        let mut source = ExternalMaskSource::new(config, concepts());
        let (rgb, truth, _) = frame();
        let err = source.masks(&rgb, &truth).unwrap_err().to_string();
        assert!(err.contains(needle) && err.contains("failed 2 times"), "{mode}: {err}");
    }
}

#[test]
fn external_source_times_out_a_hung_sidecar() {
    let sidecar = Sidecar::write();
    let config = ExternalConfig {
        frame_timeout: Duration::from_millis(300),
        max_consecutive_failures: 2,
        ..sidecar.config("hang")
    };
    let mut source = ExternalMaskSource::new(config, concepts());
    let (rgb, truth, _) = frame();
    let started = Instant::now();
    let err = source.masks(&rgb, &truth).unwrap_err().to_string();
    assert!(err.contains("no reply within 0.3 s"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(20), "bounded by the timeouts, not the sidecar's 30 s sleep");
}

#[test]
fn external_source_reports_a_sidecar_failure_without_restarting() {
    let sidecar = Sidecar::write();
    let mut source = ExternalMaskSource::new(sidecar.config("fail"), concepts());
    let (rgb, truth, _) = frame();
    for _ in 0..2 {
        let err = source.masks(&rgb, &truth).unwrap_err().to_string();
        assert!(err.contains("sidecar reported: model not loaded"), "{err}");
    }
    assert_eq!((source.restarts(), sidecar.lines("launches").len()), (0, 1));
}

#[test]
fn external_source_refuses_programs_that_are_not_sidecars() {
    let sidecar = Sidecar::write();
    let config = ExternalConfig { max_consecutive_failures: 1, ..sidecar.config("not-a-sidecar") };
    let (rgb, truth, _) = frame();
    let err = ExternalMaskSource::new(config, concepts()).masks(&rgb, &truth).unwrap_err().to_string();
    assert!(err.contains("not a `HELO` message"), "{err}");

    let missing = ExternalConfig::new("/nonexistent/segmenter", vec![]);
    let err = ExternalMaskSource::new(missing, concepts()).masks(&rgb, &truth).unwrap_err().to_string();
    assert!(err.contains("cannot start `/nonexistent/segmenter`"), "{err}");

    let err = ExternalMaskSource::new(sidecar.config("echo"), concepts()).masks(&rgb, &truth[..1]).unwrap_err();
    assert!(err.to_string().contains("asks for 2 concepts"), "{err}");
}

fn reference_script() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/grounded_sam2_sidecar.py").display().to_string()
}

#[test]
fn the_reference_sidecar_speaks_the_protocol() {
    let spec = format!("external:python3 '{}' --backend empty", reference_script());
    let task = TaskSpec::get("microwave").unwrap();
    let mut source = mask_source_from_spec(&spec, task, 0).unwrap();
    let (rgb, _, _) = frame();
    let truth = vec![Mask::from_fn(12, 10, |x, y| x == y)];
    source.reset(3).unwrap();
    for _ in 0..2 {
        assert_eq!(source.masks(&rgb, &truth).unwrap(), vec![Mask::new(12, 10)]);
    }
}

#[test]
fn the_reference_sidecar_explains_missing_packages() {
    // `-S` (no site-packages) and `-I` (no user site, no PYTHON* variables) make a Python without
    // Grounded-SAM2's packages wherever the test runs, even where torch and sam2 are installed.
    let args = vec!["-I".to_owned(), "-S".to_owned(), reference_script()];
    let config = ExternalConfig { max_consecutive_failures: 1, ..ExternalConfig::new("python3", args) };
    let (rgb, truth, _) = frame();
    let err = ExternalMaskSource::new(config, concepts()).masks(&rgb, &truth).unwrap_err().to_string();
    assert!(err.contains("exited") && err.contains("pip install"), "{err}");
}
