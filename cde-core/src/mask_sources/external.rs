//! `external:COMMAND`: masks from a segmenter process (e.g. a real Grounded-SAM2) that runs next
//! to training and speaks a small binary protocol over its stdin and stdout.
//!
//! # Protocol, version 1
//!
//! Every message, in both directions, is a 4-byte ASCII tag, a payload length (`u32`,
//! little-endian, at most 64 MiB) and the payload. All integers are little-endian.
//!
//! | direction | tag | payload |
//! |---|---|---|
//! | sidecar → client, once at start-up when the models are loaded | `HELO` | `u32 version` (= 1) |
//! | client → sidecar, once per frame | `FRAM` | `u64 episode_seed`, `u32 frame_index`, `u32 flags`, `u32 width`, `u32 height`, `u32 channels`, `u32 concepts`, then per concept `u32 byte length` + UTF-8 name, then `width * height * channels` bytes of the image (row-major, row 0 = top, RGB) |
//! | sidecar → client, the answer | `MASK` | `u32 masks` (= concepts), `u32 width`, `u32 height`, then per mask `width * height` bytes, each 0 or 1 |
//! | sidecar → client, instead of `MASK` | `FAIL` | a UTF-8 message; the frame fails with that message, the sidecar stays up |
//!
//! `flags` bit 0 (`NEW_TRACK`) is set on the first frame of an episode and on the first frame
//! after the sidecar was restarted: segment from scratch (Grounding-DINO + SAM2) rather than
//! propagate the previous masks. `frame_index` counts the episode's frames from 0. The sidecar
//! must answer frames in order, write nothing else to stdout (logs go to stderr), and exit when
//! its stdin closes.
//!
//! # Failure handling
//!
//! The client never waits without a deadline: `startup_timeout` for the greeting, `frame_timeout`
//! for each answer. A sidecar that exits, stops answering, or sends something that is not a valid
//! answer (wrong tag, sizes, mask count, or mask bytes other than 0 and 1) is killed and restarted
//! after a backoff that doubles from `initial_backoff`; after `max_consecutive_failures` failures
//! in a row the frame is an error that quotes the last failure and the sidecar's last stderr
//! lines. A program that cannot be started at all is an error at once. See
//! `docs/external_masks.md` and `scripts/grounded_sam2_sidecar.py`.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};
use crate::image::Image;
use crate::mask::Mask;
use crate::mask_source::MaskSource;

use super::check_frame;

/// The protocol version this client speaks (the `HELO` payload).
pub const PROTOCOL_VERSION: u32 = 1;

const TAG_HELLO: [u8; 4] = *b"HELO";
const TAG_FRAME: [u8; 4] = *b"FRAM";
const TAG_MASKS: [u8; 4] = *b"MASK";
const TAG_FAIL: [u8; 4] = *b"FAIL";
/// `FRAM` flag: segment from scratch (first frame of an episode, or after a restart).
const FLAG_NEW_TRACK: u32 = 1;
const MAX_PAYLOAD_BYTES: u32 = 64 << 20;
/// Stderr lines kept for error messages.
const STDERR_TAIL_LINES: usize = 20;

/// How to run and supervise an external segmenter.
#[derive(Clone, Debug, PartialEq)]
pub struct ExternalConfig {
    /// The program to start (looked up on `PATH`).
    pub program: String,
    /// Its arguments.
    pub args: Vec<String>,
    /// How long the sidecar may take to load its models and send `HELO` (default 300 s: a cold
    /// Grounded-SAM2 start downloads and loads two models).
    pub startup_timeout: Duration,
    /// How long one frame's answer may take (default 30 s).
    pub frame_timeout: Duration,
    /// Failures in a row (crash, hang, garbage) before a frame is an error (default 3).
    pub max_consecutive_failures: u32,
    /// Wait before the first restart; doubled for each further one (default 250 ms).
    pub initial_backoff: Duration,
}

impl ExternalConfig {
    /// `program args...` with the default timeouts and retry policy.
    pub fn new(program: impl Into<String>, args: Vec<String>) -> ExternalConfig {
        ExternalConfig {
            program: program.into(),
            args,
            startup_timeout: Duration::from_secs(300),
            frame_timeout: Duration::from_secs(30),
            max_consecutive_failures: 3,
            initial_backoff: Duration::from_millis(250),
        }
    }

    /// Splits `line` with [`split_command_line`] (quotes and backslashes, no expansions).
    pub fn from_command_line(line: &str) -> Result<ExternalConfig> {
        let mut words = split_command_line(line)?;
        if words.is_empty() {
            return Err(Error::MaskSource("external mask source: the command is empty".to_owned()));
        }
        let program = words.remove(0);
        Ok(ExternalConfig::new(program, words))
    }

    /// The command as one line, for logs.
    pub fn command_line(&self) -> String {
        std::iter::once(&self.program).chain(&self.args).map(|w| quote_word(w)).collect::<Vec<_>>().join(" ")
    }
}

/// The word quoted for a POSIX shell where it needs it (`shlex`).
fn quote_word(word: &str) -> String {
    shlex::try_quote(word).map_or_else(|_| format!("{word:?}"), |quoted| quoted.into_owned())
}

/// Splits a command line into words like a POSIX shell without expansions (`shlex`, after
/// Python's `shlex.split`): whitespace separates, `'...'` is literal, `"..."` allows `\"` and
/// `\\`, a backslash outside quotes escapes the next character, and `#` at a word's start begins
/// a comment. An unterminated quote or a trailing backslash is an error.
pub fn split_command_line(line: &str) -> Result<Vec<String>> {
    shlex::split(line).ok_or_else(|| {
        Error::MaskSource(format!(
            "command `{line}` has an unterminated quote or a trailing backslash; quote it as a POSIX shell would"
        ))
    })
}

/// One protocol message.
#[derive(Debug)]
struct Message {
    tag: [u8; 4],
    payload: Vec<u8>,
}

fn tag_text(tag: &[u8; 4]) -> String {
    tag.iter().map(|&b| if b.is_ascii_graphic() || b == b' ' { b as char } else { '?' }).collect()
}

fn read_message(reader: &mut impl Read) -> std::io::Result<Message> {
    let mut header = [0u8; 8];
    reader.read_exact(&mut header)?;
    let tag = [header[0], header[1], header[2], header[3]];
    let length = u32::from_le_bytes([header[4], header[5], header[6], header[7]]);
    if length > MAX_PAYLOAD_BYTES {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "message `{}` claims a {length}-byte payload (limit {MAX_PAYLOAD_BYTES}): not protocol output \
                 (does the sidecar print to stdout?)",
                tag_text(&tag)
            ),
        ));
    }
    let mut payload = vec![0u8; length as usize];
    reader.read_exact(&mut payload)?;
    Ok(Message { tag, payload })
}

fn encode_message(tag: [u8; 4], payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + payload.len());
    out.extend_from_slice(&tag);
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

fn encode_frame(episode_seed: u64, frame_index: u32, flags: u32, concepts: &[String], rgb: &Image) -> Vec<u8> {
    let mut payload = Vec::with_capacity(40 + rgb.as_bytes().len());
    payload.extend_from_slice(&episode_seed.to_le_bytes());
    for value in [frame_index, flags, rgb.width(), rgb.height(), rgb.channels(), concepts.len() as u32] {
        payload.extend_from_slice(&value.to_le_bytes());
    }
    for name in concepts {
        payload.extend_from_slice(&(name.len() as u32).to_le_bytes());
        payload.extend_from_slice(name.as_bytes());
    }
    payload.extend_from_slice(rgb.as_bytes());
    encode_message(TAG_FRAME, &payload)
}

/// Reads the `MASK` payload, checking every size against what was asked.
fn decode_masks(payload: &[u8], concepts: usize, width: u32, height: u32) -> std::result::Result<Vec<Mask>, String> {
    if payload.len() < 12 {
        return Err(format!("MASK payload of {} bytes is shorter than its 12-byte header", payload.len()));
    }
    let word = |i: usize| u32::from_le_bytes([payload[i], payload[i + 1], payload[i + 2], payload[i + 3]]);
    let (count, got_width, got_height) = (word(0), word(4), word(8));
    if count as usize != concepts {
        return Err(format!("MASK holds {count} masks for {concepts} concepts"));
    }
    if (got_width, got_height) != (width, height) {
        return Err(format!("MASK is {got_width}x{got_height} for a {width}x{height} frame"));
    }
    let pixels = width as usize * height as usize;
    let expected = 12 + concepts * pixels;
    if payload.len() != expected {
        return Err(format!("MASK payload has {} bytes, expected {expected}", payload.len()));
    }
    let body = &payload[12..];
    if let Some(position) = body.iter().position(|&b| b > 1) {
        return Err(format!("MASK byte {position} is {}; mask bytes must be 0 or 1", body[position]));
    }
    Ok(body
        .chunks_exact(pixels.max(1))
        .take(concepts)
        .map(|bytes| Mask::from_bytes(width, height, bytes).expect("chunk length is width * height"))
        .collect())
}

/// Why an attempt failed: `Fatal` is reported at once, `Retry` kills the sidecar and tries again.
enum Failure {
    Fatal(String),
    Retry(String),
}

/// A running sidecar and the threads that talk to it.
struct Sidecar {
    child: Child,
    requests: Option<Sender<Vec<u8>>>,
    replies: Receiver<std::io::Result<Message>>,
    /// Closed when the stderr reader has seen the end of the sidecar's stderr.
    stderr_done: Receiver<()>,
}

impl Sidecar {
    fn start(
        config: &ExternalConfig,
        stderr_tail: &Arc<Mutex<VecDeque<String>>>,
    ) -> std::result::Result<Sidecar, Failure> {
        let mut child = Command::new(&config.program)
            .args(&config.args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|err| {
                Failure::Fatal(format!(
                    "cannot start `{}`: {err}; check the command after `external:`",
                    config.command_line()
                ))
            })?;
        let mut stdin = child.stdin.take().expect("stdin is piped");
        let stdout: ChildStdout = child.stdout.take().expect("stdout is piped");
        let stderr = child.stderr.take().expect("stderr is piped");

        let (request_tx, request_rx) = mpsc::channel::<Vec<u8>>();
        thread::spawn(move || {
            for bytes in request_rx {
                if stdin.write_all(&bytes).and_then(|()| stdin.flush()).is_err() {
                    break;
                }
            }
        });
        let (reply_tx, reply_rx) = mpsc::channel();
        thread::spawn(move || {
            let mut stdout = BufReader::new(stdout);
            loop {
                let message = read_message(&mut stdout);
                let failed = message.is_err();
                if reply_tx.send(message).is_err() || failed {
                    break;
                }
            }
        });
        let tail = Arc::clone(stderr_tail);
        let (stderr_done_tx, stderr_done) = mpsc::channel::<()>();
        thread::spawn(move || {
            let _done = stderr_done_tx; // dropped, and so signalled, when the loop ends
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                tracing::debug!(target: "cde_core::mask_sources::external", "sidecar: {line}");
                let mut tail = tail.lock().expect("stderr tail lock is never poisoned");
                if tail.len() == STDERR_TAIL_LINES {
                    tail.pop_front();
                }
                tail.push_back(line);
            }
        });

        let mut sidecar = Sidecar { child, requests: Some(request_tx), replies: reply_rx, stderr_done };
        match sidecar.replies.recv_timeout(config.startup_timeout) {
            Ok(Ok(message)) if message.tag == TAG_HELLO => {
                let version = <[u8; 4]>::try_from(message.payload.as_slice()).map(u32::from_le_bytes);
                match version {
                    Ok(PROTOCOL_VERSION) => Ok(sidecar),
                    Ok(other) => Err(Failure::Fatal(format!(
                        "sidecar speaks protocol version {other}, this client speaks {PROTOCOL_VERSION}"
                    ))),
                    Err(_) => {
                        Err(Failure::Retry(format!("HELO payload has {} bytes, expected 4", message.payload.len())))
                    }
                }
            }
            Ok(Ok(message)) => Err(Failure::Retry(format!(
                "sidecar greeted with `{}` instead of `HELO`: is this a CDE mask sidecar?",
                tag_text(&message.tag)
            ))),
            Ok(Err(err)) if err.kind() == std::io::ErrorKind::InvalidData => {
                Err(Failure::Retry(format!("the sidecar's first output is not a `HELO` message: {err}")))
            }
            Ok(Err(err)) => Err(Failure::Retry(format!("sidecar {} before greeting ({err})", sidecar.exit_status()))),
            Err(_) => Err(Failure::Retry(format!(
                "sidecar sent no `HELO` within {:.1} s",
                config.startup_timeout.as_secs_f64()
            ))),
        }
    }

    /// `exited with status N` once the process is gone, else `is still running`.
    fn exit_status(&mut self) -> String {
        let deadline = Instant::now() + Duration::from_millis(200);
        loop {
            match self.child.try_wait() {
                Ok(Some(status)) => return format!("exited ({status})"),
                Ok(None) if Instant::now() < deadline => thread::sleep(Duration::from_millis(10)),
                _ => return "closed its stdout".to_owned(),
            }
        }
    }

    /// Kills the process at once (dropping it then collects its last stderr lines).
    fn kill(mut self) {
        self.requests = None;
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Sidecar {
    fn drop(&mut self) {
        // Closing stdin asks the sidecar to exit; kill it if it has not within a second.
        self.requests = None;
        let deadline = Instant::now() + Duration::from_secs(1);
        let exited = loop {
            match self.child.try_wait() {
                Ok(Some(_)) => break true,
                Ok(None) if Instant::now() < deadline => thread::sleep(Duration::from_millis(10)),
                _ => break false,
            }
        };
        if !exited {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        // Give its last stderr lines a moment to arrive, so an error that follows can quote them.
        let _ = self.stderr_done.recv_timeout(Duration::from_millis(500));
    }
}

/// The external mask source (see the [module docs](self) for the protocol).
pub struct ExternalMaskSource {
    config: ExternalConfig,
    concepts: Vec<String>,
    sidecar: Option<Sidecar>,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
    episode_seed: u64,
    frame_index: u32,
    /// The next frame must be segmented from scratch (new episode, or a restarted sidecar).
    new_track: bool,
    /// Restarts so far, for logs.
    restarts: u32,
}

impl ExternalMaskSource {
    /// A source that starts `config`'s program on the first frame and asks it for `concepts`.
    pub fn new(config: ExternalConfig, concepts: Vec<String>) -> ExternalMaskSource {
        ExternalMaskSource {
            config,
            concepts,
            sidecar: None,
            stderr_tail: Arc::new(Mutex::new(VecDeque::new())),
            episode_seed: 0,
            frame_index: 0,
            new_track: true,
            restarts: 0,
        }
    }

    /// How many times the sidecar was restarted after a failure.
    pub fn restarts(&self) -> u32 {
        self.restarts
    }

    fn stderr_tail(&self) -> String {
        let tail = self.stderr_tail.lock().expect("stderr tail lock is never poisoned");
        if tail.is_empty() {
            "(nothing on stderr)".to_owned()
        } else {
            tail.iter().cloned().collect::<Vec<_>>().join(" | ")
        }
    }

    fn attempt(&mut self, rgb: &Image) -> std::result::Result<Vec<Mask>, Failure> {
        if self.sidecar.is_none() {
            self.sidecar = Some(Sidecar::start(&self.config, &self.stderr_tail)?);
            tracing::info!(command = %self.config.command_line(), "external mask sidecar started");
        }
        let sidecar = self.sidecar.as_mut().expect("started above");
        let flags = if self.new_track { FLAG_NEW_TRACK } else { 0 };
        let request = encode_frame(self.episode_seed, self.frame_index, flags, &self.concepts, rgb);
        let sent = sidecar.requests.as_ref().is_some_and(|requests| requests.send(request).is_ok());
        if !sent {
            return Err(Failure::Retry(format!("sidecar {} (its stdin is closed)", sidecar.exit_status())));
        }
        match sidecar.replies.recv_timeout(self.config.frame_timeout) {
            Ok(Ok(message)) if message.tag == TAG_MASKS => {
                decode_masks(&message.payload, self.concepts.len(), rgb.width(), rgb.height())
                    .map_err(|why| Failure::Retry(format!("malformed reply: {why}")))
            }
            Ok(Ok(message)) if message.tag == TAG_FAIL => {
                Err(Failure::Fatal(format!("sidecar reported: {}", String::from_utf8_lossy(&message.payload))))
            }
            Ok(Ok(message)) => Err(Failure::Retry(format!(
                "malformed reply: unexpected message `{}` (expected `MASK` or `FAIL`)",
                tag_text(&message.tag)
            ))),
            Ok(Err(err)) if err.kind() == std::io::ErrorKind::InvalidData => {
                Err(Failure::Retry(format!("malformed reply: {err}")))
            }
            Ok(Err(_)) | Err(RecvTimeoutError::Disconnected) => {
                Err(Failure::Retry(format!("sidecar {} during frame {}", sidecar.exit_status(), self.frame_index)))
            }
            Err(RecvTimeoutError::Timeout) => Err(Failure::Retry(format!(
                "no reply within {:.1} s for frame {}",
                self.config.frame_timeout.as_secs_f64(),
                self.frame_index
            ))),
        }
    }
}

impl MaskSource for ExternalMaskSource {
    fn describe(&self) -> String {
        format!("external({})", self.config.command_line())
    }

    fn reset(&mut self, episode_seed: u64) -> Result<()> {
        self.episode_seed = episode_seed;
        self.frame_index = 0;
        self.new_track = true;
        Ok(())
    }

    fn masks(&mut self, rgb: &Image, ground_truth: &[Mask]) -> Result<Vec<Mask>> {
        check_frame(rgb, ground_truth)?;
        if ground_truth.len() != self.concepts.len() {
            return Err(Error::MaskSource(format!(
                "external source asks for {} concepts ({}) but the env gives {} ground-truth masks",
                self.concepts.len(),
                self.concepts.join(", "),
                ground_truth.len()
            )));
        }
        let mut failures = 0;
        loop {
            match self.attempt(rgb) {
                Ok(masks) => {
                    self.frame_index += 1;
                    self.new_track = false;
                    return Ok(masks);
                }
                Err(Failure::Fatal(message)) => {
                    return Err(Error::MaskSource(format!(
                        "external `{}`: {message}; stderr: {}",
                        self.config.command_line(),
                        self.stderr_tail()
                    )));
                }
                Err(Failure::Retry(message)) => {
                    failures += 1;
                    if let Some(sidecar) = self.sidecar.take() {
                        sidecar.kill();
                    }
                    self.new_track = true;
                    if failures >= self.config.max_consecutive_failures.max(1) {
                        return Err(Error::MaskSource(format!(
                            "external `{}` failed {failures} times in a row; last failure: {message}; \
                             last stderr lines: {}",
                            self.config.command_line(),
                            self.stderr_tail()
                        )));
                    }
                    let backoff = self.config.initial_backoff.saturating_mul(1 << (failures - 1).min(16));
                    tracing::warn!(
                        command = %self.config.command_line(),
                        failures,
                        "external mask sidecar failed ({message}); restarting in {:.2} s",
                        backoff.as_secs_f64()
                    );
                    thread::sleep(backoff);
                    self.restarts += 1;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_lines_split_like_a_shell() {
        let words = split_command_line(r#"python3  'my script.py' --name "a \"b\"" c\ d"#).unwrap();
        assert_eq!(words, ["python3", "my script.py", "--name", "a \"b\"", "c d"]);
        assert!(split_command_line("python3 'oops").unwrap_err().to_string().contains("unterminated quote"));
        assert!(split_command_line(r"python3 oops\\").is_ok() && split_command_line("python3 oops\\").is_err());
        assert_eq!(split_command_line("  ").unwrap(), Vec::<String>::new());
        let config = ExternalConfig::from_command_line("python3 'my script.py'").unwrap();
        assert_eq!(config.command_line(), "python3 'my script.py'");
    }

    #[test]
    fn frames_encode_as_documented() {
        let rgb = Image::from_raw(2, 1, 3, vec![1, 2, 3, 4, 5, 6]).unwrap();
        let bytes = encode_frame(7, 3, FLAG_NEW_TRACK, &["cube".to_owned()], &rgb);
        let message = read_message(&mut bytes.as_slice()).unwrap();
        assert_eq!(&message.tag, b"FRAM");
        let p = &message.payload;
        assert_eq!(u64::from_le_bytes(p[0..8].try_into().unwrap()), 7);
        let words: Vec<u32> = p[8..32].chunks(4).map(|c| u32::from_le_bytes(c.try_into().unwrap())).collect();
        assert_eq!(words, [3, 1, 2, 1, 3, 1]);
        assert_eq!(u32::from_le_bytes(p[32..36].try_into().unwrap()), 4);
        assert_eq!(&p[36..40], b"cube");
        assert_eq!(&p[40..], &[1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn mask_replies_are_checked() {
        let reply = |count: u32, w: u32, h: u32, body: &[u8]| {
            let mut p = Vec::new();
            for v in [count, w, h] {
                p.extend_from_slice(&v.to_le_bytes());
            }
            p.extend_from_slice(body);
            p
        };
        let masks = decode_masks(&reply(1, 2, 2, &[1, 0, 0, 1]), 1, 2, 2).unwrap();
        assert_eq!(masks[0], Mask::from_fn(2, 2, |x, y| x == y));
        assert!(decode_masks(&reply(2, 2, 2, &[0; 8]), 1, 2, 2).unwrap_err().contains("2 masks for 1"));
        assert!(decode_masks(&reply(1, 3, 2, &[0; 6]), 1, 2, 2).unwrap_err().contains("3x2"));
        assert!(decode_masks(&reply(1, 2, 2, &[0; 3]), 1, 2, 2).unwrap_err().contains("expected 16"));
        assert!(decode_masks(&reply(1, 2, 2, &[0, 255, 0, 0]), 1, 2, 2).unwrap_err().contains("must be 0 or 1"));
        assert!(decode_masks(&[0; 5], 1, 2, 2).unwrap_err().contains("shorter"));
    }

    #[test]
    fn oversized_headers_are_rejected_without_allocating() {
        let err = read_message(&mut b"garbage!\n".as_slice()).unwrap_err();
        assert_eq!(err.kind(), std::io::ErrorKind::InvalidData);
        assert!(err.to_string().contains("not protocol output"), "{err}");
    }
}
