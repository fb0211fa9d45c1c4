//! Every built-in method's numbers, held bit for bit to a committed fixture.
//!
//! Each case builds an agent from a fixed seed on the CPU (flex), then records as exact bits:
//! the collection-time intrinsic rewards and the explore and deploy actions on a fixed pair of
//! observations, every metric of a few updates on fixed batches, the same acting numbers after
//! the updates, and a CRC32C of the checkpoint's weights and of its optimizer state. A refactor of the
//! agent (the update, the exploration methods, the acting API) must leave every one of them
//! unchanged; the failure lists each (case, quantity) that moved.
//!
//! The numbers are those of this build on the CPU that wrote them: the conv kernels' GEMM picks
//! its SIMD path at run time, so a CPU with another instruction set (AVX-512 against AVX2, or
//! another architecture) may round differently. On such a CPU the test says so and holds every
//! value to 1e-3 relative instead (round-off moves them by about 1e-6; a change of the algorithm
//! by far more). A deliberate change of the numbers regenerates the fixture with
//!
//! ```text
//! CDE_WRITE_FINGERPRINTS=1 cargo test --workspace --release -- fingerprint
//! ```
//!
//! and the diff of `tests/fixtures/fingerprints.txt` shows what changed. A change of the
//! checkpoint's layout alone moves only the two `checkpoint/` lines.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

use cde_agents::{Agent, AgentConfig, ConceptInput, DeviceKind, IntrinsicTiming, Method, burn_device, simd_level};

use crate::common::{random_batch, small_config};

/// The agent's seed in every case.
const SEED: u64 = 11;
/// Updates per case, each on its own batch.
const UPDATES: u64 = 3;
/// Samples per update batch.
const BATCH_SIZE: usize = 8;
/// Observations acted on (and rewarded at collection) before and after the updates.
const OBSERVATIONS: usize = 2;
/// The env step the updates start at; acting uses the step after the last update.
const FIRST_STEP: u64 = 50;
/// Set to `1` to rewrite the fixture from this build instead of comparing with it.
const WRITE_VAR: &str = "CDE_WRITE_FINGERPRINTS";

fn fixture_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fingerprints.txt")
}

/// Every built-in method with the tests' small config, plus the settings that take other code
/// paths through the update: rewards at update time, and CDE with its trunk beside c.
fn cases() -> Vec<(String, AgentConfig)> {
    let mut cases: Vec<(String, AgentConfig)> = Method::ALL.iter().map(|&m| (m.name().to_owned(), small_config(m))).collect();
    for method in [Method::Rgbm, Method::Cde, Method::RgbDrnd] {
        let config = AgentConfig { intrinsic_timing: IntrinsicTiming::Update, ..small_config(method) };
        cases.push((format!("{method}+update-timing"), config));
    }
    let mut config = small_config(Method::Cde);
    config.cde.input = ConceptInput::TrunkAndConcept;
    cases.push(("cde+trunk-and-concept".to_owned(), config));
    cases
}

/// The recorded quantities of one case, in order: (`case quantity`, bits as hex, value).
struct Record(Vec<(String, String, String)>);

impl Record {
    fn f64(&mut self, case: &str, quantity: &str, value: f64) {
        self.0.push((format!("{case} {quantity}"), format!("{:016x}", value.to_bits()), format!("{value:e}")));
    }

    fn f32s(&mut self, case: &str, quantity: &str, values: &[f32]) {
        for (i, v) in values.iter().enumerate() {
            self.0.push((format!("{case} {quantity}[{i}]"), format!("{:08x}", v.to_bits()), format!("{v:e}")));
        }
    }

    fn u32(&mut self, case: &str, quantity: &str, value: u32) {
        self.0.push((format!("{case} {quantity}"), format!("{value:08x}"), value.to_string()));
    }
}

/// The collection-time rewards and both actions on the fixed observations, under `stage`.
fn record_acting(record: &mut Record, case: &str, stage: &str, agent: &mut Agent, config: &AgentConfig, step: u64) {
    let observations = random_batch(config, OBSERVATIONS, 1_000);
    let masks = config.method.uses_masks().then_some(observations.obs_masks.as_slice());
    let counts = config.method.uses_masks().then_some(observations.obs_clean_counts.as_slice());
    let rewards = agent.collection_rewards(&observations.obs, masks, OBSERVATIONS, step).unwrap();
    record.f32s(case, &format!("{stage}/collection_reward"), &rewards);
    let explore = agent.act_batch(&observations.obs, masks, counts, OBSERVATIONS, step, false).unwrap();
    record.f32s(case, &format!("{stage}/act_explore"), &explore);
    let deploy = agent.act_batch(&observations.obs, masks, counts, OBSERVATIONS, step, true).unwrap();
    record.f32s(case, &format!("{stage}/act_deploy"), &deploy);
}

fn record_case(record: &mut Record, case: &str, config: &AgentConfig) {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let mut agent = Agent::new(config.clone(), &device, SEED).unwrap();
    record_acting(record, case, "init", &mut agent, config, FIRST_STEP);
    for i in 0..UPDATES {
        let metrics = agent.update(&random_batch(config, BATCH_SIZE, i), FIRST_STEP + i).unwrap();
        for (name, value) in metrics.iter() {
            record.f64(case, &format!("update{i}/{name}"), value);
        }
    }
    record_acting(record, case, "trained", &mut agent, config, FIRST_STEP + UPDATES);
    let dir = tempfile::tempdir().unwrap();
    agent.save(dir.path()).unwrap();
    for (file, quantity) in [(cde_agents::WEIGHTS_FILE, "weights_crc32c"), (cde_agents::OPTIMIZER_FILE, "optimizer_crc32c")] {
        record.u32(case, &format!("checkpoint/{quantity}"), cde_agents::tensors_crc32c(&std::fs::read(dir.path().join(file)).unwrap()).unwrap());
    }
}

/// The fixture's line naming the CPU it was written on.
const CPU_LINE: &str = "# cpu: ";

fn render(record: &Record) -> String {
    let mut text = format!(
        "# Bit fingerprints of every built-in method: cde-agents/tests/it/fingerprint.rs writes and checks them.\n\
         # Regenerate deliberately: CDE_WRITE_FINGERPRINTS=1 cargo test --workspace --release -- fingerprint\n\
         {CPU_LINE}{}\n\
         # case quantity bits value\n",
        simd_level()
    );
    for (key, bits, value) in &record.0 {
        writeln!(text, "{key} {bits} {value}").unwrap();
    }
    text
}

/// `case quantity` -> (bits, value), from the fixture's text.
fn parse(text: &str) -> BTreeMap<String, (String, String)> {
    text.lines()
        .filter(|line| !line.starts_with('#') && !line.trim().is_empty())
        .map(|line| {
            let fields: Vec<&str> = line.split_whitespace().collect();
            assert_eq!(fields.len(), 4, "fixture line {line:?} is not `case quantity bits value`");
            (format!("{} {}", fields[0], fields[1]), (fields[2].to_owned(), fields[3].to_owned()))
        })
        .collect()
}

/// On a CPU of another SIMD level than the fixture's, values are held to this relative distance
/// (float32 round-off through three updates moves them by about 1e-6) and the checkpoint CRCs,
/// which any last bit moves, are not compared.
const OTHER_CPU_RELATIVE_TOLERANCE: f64 = 1e-3;

fn close(want: &str, got: &str) -> bool {
    match (want.parse::<f64>(), got.parse::<f64>()) {
        (Ok(w), Ok(g)) => (w - g).abs() <= OTHER_CPU_RELATIVE_TOLERANCE * w.abs().max(g.abs()).max(1e-3),
        _ => want == got,
    }
}

#[test]
fn every_built_in_method_matches_its_committed_fingerprint() {
    let mut record = Record(Vec::new());
    for (case, config) in cases() {
        record_case(&mut record, &case, &config);
    }
    let path = fixture_path();
    if std::env::var(WRITE_VAR).as_deref() == Ok("1") {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, render(&record)).unwrap();
        println!("wrote {} ({} quantities)", path.display(), record.0.len());
        return;
    }
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|err| panic!("reading {}: {err}; write it with {WRITE_VAR}=1", path.display()));
    let expected = parse(&text);
    let written_on = text.lines().find_map(|line| line.strip_prefix(CPU_LINE)).unwrap_or("an unnamed CPU");
    let same_cpu = written_on == simd_level();
    if !same_cpu {
        eprintln!(
            "fingerprint: {} was written on {written_on}, this CPU is {}: comparing values to {OTHER_CPU_RELATIVE_TOLERANCE:e} \
             relative instead of bit for bit, checkpoint CRCs not compared",
            path.display(),
            simd_level()
        );
    }
    let mut moved = Vec::new();
    let mut seen = BTreeMap::new();
    for (key, bits, value) in &record.0 {
        seen.insert(key.clone(), ());
        match expected.get(key) {
            Some((want, _)) if want == bits => {}
            Some(_) if !same_cpu && key.contains(" checkpoint/") => {}
            Some((_, want_value)) if !same_cpu && close(want_value, value) => {}
            Some((want, want_value)) => moved.push(format!("  {key}: fixture {want} ({want_value}), now {bits} ({value})")),
            None => moved.push(format!("  {key}: new, not in the fixture ({value})")),
        }
    }
    for key in expected.keys().filter(|k| !seen.contains_key(*k)) {
        moved.push(format!("  {key}: in the fixture, no longer produced"));
    }
    assert!(
        moved.is_empty(),
        "{} of {} fingerprinted quantities moved against {} (written on {written_on}, this CPU is {}):\n{}\n\
         If the change is deliberate (or this CPU rounds its GEMMs differently), regenerate with \
         {WRITE_VAR}=1 cargo test --workspace --release -- fingerprint, and commit the fixture's diff",
        moved.len(),
        record.0.len(),
        path.display(),
        simd_level(),
        moved.join("\n")
    );
}
