//! Concept extraction: from a task description to the names of the objects whose masks the agent
//! learns, as in the paper's first step (an LLM asked for "a list of objects to interact with").
//!
//! Three sources, chosen with [`ConceptSource`]:
//!
//! - `registered` (the offline default): the task's registered concepts ([`TaskSpec::concepts`],
//!   the paper's GPT-4 answer for Microwave and our reading for the others); free text that is not
//!   a registered description falls back to the rules;
//! - `rules`: [`extract_object_phrases`], a rule-based reading of imperative English ("open the
//!   microwave door" gives `microwave door`);
//! - `llm`: an OpenAI-compatible chat-completions endpoint ([`LlmConfig`]: URL, model, and the
//!   name of the environment variable holding the key) asked the paper's prompt
//!   ([`concept_prompt`]); the answer is parsed with [`parse_python_list`], which tolerates quotes
//!   of either kind, code fences and surrounding text.
//!
//! With a cache directory (the run directory), the LLM's answer is written to `concepts.json`
//! before it is used and read back on later runs with the same model and prompt, so a resumed or
//! repeated run gets the same concepts without asking again.
//!
//! Transport failures, timeouts and HTTP 429/5xx are retried with a doubling backoff; other HTTP
//! statuses and unparseable answers are errors at once. Every request has a deadline.
//!
//! ```
//! use cde_core::{ConceptExtractor, ConceptSource, TaskSpec, parse_python_list};
//!
//! let registered = ConceptExtractor::new(ConceptSource::Registered);
//! assert_eq!(registered.for_task(TaskSpec::get("microwave")?)?, ["microwave door handle"]);
//!
//! let rules = ConceptExtractor::new(ConceptSource::Rules);
//! assert_eq!(rules.for_description("Pick up the red block and put it in the bowl.")?, ["red block", "bowl"]);
//!
//! let reply = "Sure! ```python\n['microwave door handle']\n```";
//! assert_eq!(parse_python_list(reply).unwrap(), ["microwave door handle"]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::task::TaskSpec;

/// What can go wrong while extracting concepts.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConceptError {
    /// The rule-based reader found no object phrase in the text.
    #[error("no object phrase found in `{text}`; phrase the task as an instruction (`open the microwave door`)")]
    NoObjects {
        /// The text that was read.
        text: String,
    },
    /// The environment variable that should hold the API key is not set.
    #[error("the LLM API key variable `{var}` is not set; export it or configure `api_key_env` to another name")]
    MissingApiKey {
        /// The variable's name.
        var: String,
    },
    /// An `https://` URL while this build has no TLS.
    #[error(
        "`{url}` needs TLS, which this build of cde-core lacks; rebuild with `--features cde-core/https` or use an http:// endpoint"
    )]
    HttpsDisabled {
        /// The URL.
        url: String,
    },
    /// Every attempt timed out.
    #[error(
        "LLM request to {url} timed out after {timeout_s:.1} s, {attempts} attempt(s); raise `timeout_s` or check the server"
    )]
    Timeout {
        /// The endpoint.
        url: String,
        /// Attempts made.
        attempts: u32,
        /// The per-attempt deadline, seconds.
        timeout_s: f64,
    },
    /// The server answered with a non-success HTTP status.
    #[error("LLM request to {url} failed with HTTP {status} after {attempts} attempt(s): {body}")]
    Status {
        /// The endpoint.
        url: String,
        /// The last HTTP status.
        status: u16,
        /// Attempts made.
        attempts: u32,
        /// The start of the response body.
        body: String,
    },
    /// The request could not be made or completed (connection refused, reset, bad URL, ...).
    #[error("LLM request to {url} failed after {attempts} attempt(s): {message}")]
    Transport {
        /// The endpoint.
        url: String,
        /// Attempts made.
        attempts: u32,
        /// What the HTTP client said.
        message: String,
    },
    /// The server's answer is not a chat completion holding a Python list of names.
    #[error("malformed LLM reply from {url}: {reason}; reply starts with: {excerpt}")]
    MalformedReply {
        /// The endpoint.
        url: String,
        /// What is wrong.
        reason: String,
        /// The start of the reply.
        excerpt: String,
    },
    /// The cache file could not be read or written.
    #[error("concept cache {path}: {message}")]
    Cache {
        /// The cache file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A [`ConceptSource`] string that is not `registered`, `rules` or `llm`.
    #[error("unknown concept source `{0}`; valid sources are: registered, rules, llm")]
    UnknownSource(String),
}

/// The paper's prompt for `description` (section 3.1, with GPT-4).
pub fn concept_prompt(description: &str) -> String {
    format!(
        "Task description: \"{description}\". Give me a list of objects to interact with in order to solve the task. \
         Please return a Python list. Do not output anything else."
    )
}

/// Where concept names come from.
#[derive(Clone, Debug, PartialEq)]
pub enum ConceptSource {
    /// The task registry's concepts (offline, the default); free text falls back to the rules.
    Registered,
    /// The rule-based phrase reader.
    Rules,
    /// An OpenAI-compatible chat-completions endpoint.
    Llm(LlmConfig),
}

impl FromStr for ConceptSource {
    type Err = ConceptError;

    /// `registered`, `rules`, or `llm` (with [`LlmConfig::default`]: a local server).
    fn from_str(text: &str) -> Result<ConceptSource, ConceptError> {
        match text.trim() {
            "registered" => Ok(ConceptSource::Registered),
            "rules" => Ok(ConceptSource::Rules),
            "llm" => Ok(ConceptSource::Llm(LlmConfig::default())),
            other => Err(ConceptError::UnknownSource(other.to_owned())),
        }
    }
}

impl fmt::Display for ConceptSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConceptSource::Registered => f.write_str("registered"),
            ConceptSource::Rules => f.write_str("rules"),
            ConceptSource::Llm(config) => write!(f, "llm({} at {})", config.model, config.url),
        }
    }
}

/// An OpenAI-compatible chat-completions endpoint (OpenAI, vLLM, llama.cpp's server, Ollama, ...).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LlmConfig {
    /// The API's base URL (`http://127.0.0.1:8000/v1`); `/chat/completions` is appended unless the
    /// URL already ends with it. `https://` needs the `https` feature.
    pub url: String,
    /// The model name sent in the request (the paper used GPT-4).
    pub model: String,
    /// Name of the environment variable holding the API key, sent as a bearer token; `None` sends
    /// no key (local servers). The key itself is never stored or logged.
    pub api_key_env: Option<String>,
    /// Deadline of one attempt, connect to last byte, seconds.
    pub timeout_s: f64,
    /// Attempts before giving up on timeouts, transport errors and HTTP 429/5xx.
    pub max_attempts: u32,
    /// Wait before the second attempt, doubled for each further one, seconds.
    pub retry_backoff_s: f64,
}

impl Default for LlmConfig {
    fn default() -> Self {
        LlmConfig {
            url: "http://127.0.0.1:8000/v1".to_owned(),
            model: "gpt-4".to_owned(),
            api_key_env: None,
            timeout_s: 60.0,
            max_attempts: 3,
            retry_backoff_s: 1.0,
        }
    }
}

impl LlmConfig {
    /// The chat-completions endpoint.
    pub fn endpoint(&self) -> String {
        let base = self.url.trim_end_matches('/');
        if base.ends_with("/chat/completions") { base.to_owned() } else { format!("{base}/chat/completions") }
    }
}

/// The answer of one LLM query: what was asked, what came back, what was read from it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LlmAnswer {
    /// The model asked.
    pub model: String,
    /// The endpoint asked.
    pub url: String,
    /// The prompt sent.
    pub prompt: String,
    /// The assistant message's content, verbatim.
    pub reply: String,
    /// The parsed concept names.
    pub concepts: Vec<String>,
}

/// Sends the paper's prompt to an OpenAI-compatible endpoint and parses the answer.
#[derive(Debug)]
pub struct LlmClient {
    config: LlmConfig,
    agent: ureq::Agent,
}

impl LlmClient {
    /// A client for `config` (no request is made yet).
    pub fn new(config: LlmConfig) -> LlmClient {
        let mut builder = ureq::Agent::config_builder()
            .timeout_global(Some(Duration::from_secs_f64(config.timeout_s.max(0.001))))
            .http_status_as_error(false);
        if is_loopback_url(&config.url) {
            // No proxy can reach this machine's loopback server; ignore `HTTP_PROXY` for it.
            builder = builder.proxy(None);
        }
        let agent: ureq::Agent = builder.build().into();
        LlmClient { config, agent }
    }

    /// Asks for the objects of `description`, retrying per [`LlmConfig`].
    pub fn ask(&self, description: &str) -> Result<LlmAnswer, ConceptError> {
        let url = self.config.endpoint();
        if url.starts_with("https://") && !cfg!(feature = "https") {
            return Err(ConceptError::HttpsDisabled { url });
        }
        let key = match &self.config.api_key_env {
            Some(var) => Some(std::env::var(var).map_err(|_| ConceptError::MissingApiKey { var: var.clone() })?),
            None => None,
        };
        let prompt = concept_prompt(description);
        let body = serde_json::json!({
            "model": self.config.model,
            "messages": [{"role": "user", "content": prompt}],
            "temperature": 0,
        })
        .to_string();
        let attempts = self.config.max_attempts.max(1);
        let mut backoff = Duration::from_secs_f64(self.config.retry_backoff_s.max(0.0));
        let mut attempt = 0;
        loop {
            attempt += 1;
            let retryable = match self.post(&url, key.as_deref(), &body) {
                Ok((status, text)) if (200..300).contains(&status) => {
                    let reply = chat_content(&text).map_err(|reason| ConceptError::MalformedReply {
                        url: url.clone(),
                        reason,
                        excerpt: excerpt(&text),
                    })?;
                    let concepts = parse_python_list(&reply).map_err(|reason| ConceptError::MalformedReply {
                        url: url.clone(),
                        reason,
                        excerpt: excerpt(&reply),
                    })?;
                    return Ok(LlmAnswer { model: self.config.model.clone(), url, prompt, reply, concepts });
                }
                Ok((status, text)) => {
                    let error =
                        ConceptError::Status { url: url.clone(), status, attempts: attempt, body: excerpt(&text) };
                    if status != 429 && status < 500 {
                        return Err(error);
                    }
                    error
                }
                Err(ureq::Error::Timeout(_)) => {
                    ConceptError::Timeout { url: url.clone(), attempts: attempt, timeout_s: self.config.timeout_s }
                }
                Err(err @ (ureq::Error::Io(_) | ureq::Error::ConnectionFailed | ureq::Error::HostNotFound)) => {
                    ConceptError::Transport { url: url.clone(), attempts: attempt, message: err.to_string() }
                }
                Err(err) => {
                    return Err(ConceptError::Transport {
                        url: url.clone(),
                        attempts: attempt,
                        message: err.to_string(),
                    });
                }
            };
            if attempt >= attempts {
                return Err(retryable);
            }
            tracing::warn!(attempt, "LLM request failed ({retryable}); retrying in {:.2} s", backoff.as_secs_f64());
            std::thread::sleep(backoff);
            backoff = backoff.saturating_mul(2);
        }
    }

    fn post(&self, url: &str, key: Option<&str>, body: &str) -> Result<(u16, String), ureq::Error> {
        let mut request = self.agent.post(url).header("Content-Type", "application/json");
        if let Some(key) = key {
            request = request.header("Authorization", format!("Bearer {key}"));
        }
        let mut response = request.send(body)?;
        let status = response.status().as_u16();
        let text = response.body_mut().read_to_string()?;
        Ok((status, text))
    }
}

/// Whether `url`'s host is this machine (`localhost`, `127.x.x.x`, `[::1]`).
fn is_loopback_url(url: &str) -> bool {
    let rest = url.split_once("://").map_or(url, |(_, rest)| rest);
    let authority = rest.split('/').next().unwrap_or_default();
    let host = authority.rsplit_once('@').map_or(authority, |(_, host)| host);
    let host = if let Some(bracketed) = host.strip_prefix('[') {
        bracketed.split(']').next().unwrap_or_default()
    } else {
        host.split(':').next().unwrap_or_default()
    };
    host.eq_ignore_ascii_case("localhost")
        || host.parse::<std::net::IpAddr>().is_ok_and(|address| address.is_loopback())
}

fn excerpt(text: &str) -> String {
    const LIMIT: usize = 200;
    match text.char_indices().nth(LIMIT) {
        Some((end, _)) => format!("{}...", &text[..end]),
        None => text.to_owned(),
    }
}

/// The first choice's message content of a chat-completions response body.
fn chat_content(body: &str) -> Result<String, String> {
    let value: serde_json::Value = serde_json::from_str(body).map_err(|err| format!("body is not JSON ({err})"))?;
    value
        .pointer("/choices/0/message/content")
        .and_then(|content| content.as_str())
        .map(str::to_owned)
        .ok_or_else(|| "no `choices[0].message.content` string in the response".to_owned())
}

/// Reads the first Python list of strings in `text`: `["a", 'b']`, inside a code fence or after
/// a preamble, with escapes, a trailing comma, and anything after the closing bracket ignored.
/// Bare words (`[cube, table]`) are accepted too. Empty entries are dropped; a list with no name
/// in it, a number, or a nested list is an error that says so.
pub fn parse_python_list(text: &str) -> Result<Vec<String>, String> {
    let start = text.find('[').ok_or_else(|| "no `[` in the reply: not a Python list".to_owned())?;
    let mut chars = text[start + 1..].chars().peekable();
    let mut items = Vec::new();
    loop {
        while chars.next_if(|c| c.is_whitespace() || *c == ',').is_some() {}
        let Some(&c) = chars.peek() else {
            return Err("the list is not closed with `]`".to_owned());
        };
        match c {
            ']' => break,
            '"' | '\'' => {
                chars.next();
                let mut item = String::new();
                loop {
                    match chars.next() {
                        Some('\\') => match chars.next() {
                            Some('n') => item.push(' '),
                            Some('t') => item.push(' '),
                            Some(other) => item.push(other),
                            None => return Err("the list ends inside a string".to_owned()),
                        },
                        Some(q) if q == c => break,
                        Some(other) => item.push(other),
                        None => return Err("a string in the list is not closed".to_owned()),
                    }
                }
                items.push(item);
            }
            '[' => return Err("nested lists are not concept names".to_owned()),
            _ => {
                let mut item = String::new();
                while let Some(next) = chars.next_if(|c| *c != ',' && *c != ']') {
                    item.push(next);
                }
                let item = item.trim();
                if item.parse::<f64>().is_ok() || matches!(item, "None" | "True" | "False") {
                    return Err(format!("`{item}` in the list is not an object name"));
                }
                items.push(item.to_owned());
            }
        }
        while chars.next_if(|c| c.is_whitespace()).is_some() {}
        match chars.peek() {
            Some(',') | Some(']') => {}
            Some(other) => return Err(format!("unexpected `{other}` after a list item")),
            None => return Err("the list is not closed with `]`".to_owned()),
        }
    }
    let names: Vec<String> = items
        .into_iter()
        .map(|item| item.split_whitespace().collect::<Vec<_>>().join(" "))
        .filter(|item| !item.is_empty())
        .collect();
    if names.is_empty() {
        return Err("the list names no object".to_owned());
    }
    Ok(names)
}

const VERBS: &[&str] = &[
    "open",
    "close",
    "shut",
    "turn",
    "twist",
    "rotate",
    "flip",
    "switch",
    "toggle",
    "lift",
    "raise",
    "lower",
    "pick",
    "grab",
    "grasp",
    "hold",
    "take",
    "put",
    "place",
    "set",
    "move",
    "push",
    "pull",
    "slide",
    "press",
    "drag",
    "drop",
    "insert",
    "remove",
    "stack",
    "pour",
    "wipe",
    "reach",
    "go",
    "get",
    "bring",
    "carry",
    "unlock",
    "lock",
    "activate",
    "deactivate",
    "start",
    "stop",
    "use",
    "touch",
    "tap",
    "hit",
    "throw",
    "fold",
    "unfold",
    "hang",
    "fill",
    "cut",
    "poke",
    "knock",
    "find",
    "locate",
    "approach",
    "align",
    "adjust",
    "ignite",
    "light",
    "fetch",
    "release",
    "empty",
];
const PARTICLES: &[&str] = &["up", "down", "on", "off", "out", "over", "away", "back", "around"];
const DETERMINERS: &[&str] =
    &["the", "a", "an", "this", "that", "these", "those", "its", "their", "his", "her", "my", "your", "our", "some"];
const ADVERBS: &[&str] = &["please", "carefully", "slowly", "quickly", "gently", "fully", "then", "now", "first"];
const PREPOSITIONS: &[&str] = &[
    "in", "into", "on", "onto", "to", "toward", "towards", "from", "with", "at", "inside", "under", "over", "near",
    "beside", "behind", "above", "below", "by", "until", "so", "using", "through", "across", "between", "off", "for",
];
const PRONOUNS: &[&str] = &["it", "them", "this", "that", "one", "itself"];
/// Phrase heads that name a place or direction, not an object.
const NON_OBJECTS: &[&str] = &[
    "left",
    "right",
    "up",
    "down",
    "side",
    "way",
    "position",
    "degrees",
    "degree",
    "angle",
    "top",
    "bottom",
    "front",
    "back",
    "end",
    "direction",
    "state",
    "goal",
    "target",
    "place",
    "location",
    "clockwise",
    "counterclockwise",
];

/// Reads object phrases out of an instruction: clauses split at punctuation, `and` and `then`;
/// in each, a leading verb, its particles and determiners are dropped, phrases are split at
/// prepositions, `X of the Y` becomes `Y X`, and pronouns and directions are skipped. Order is
/// kept and duplicates are dropped.
///
/// `"Open the microwave door"` gives `["microwave door"]`; `"Put the cup into the sink"` gives
/// `["cup", "sink"]`; `"Grab the handle of the drawer"` gives `["drawer handle"]`.
pub fn extract_object_phrases(text: &str) -> Result<Vec<String>, ConceptError> {
    let lowered = text.to_lowercase();
    let cleaned: String =
        lowered.chars().map(|c| if c.is_alphanumeric() || c == '-' || c == '\'' { c } else { ' ' }).collect();
    let clause_breaks: String = lowered.chars().map(|c| if ".,;:!?()\"\n".contains(c) { '|' } else { ' ' }).collect();
    // Re-join words with clause markers where the original had punctuation.
    let mut tokens: Vec<String> = Vec::new();
    let mut word = String::new();
    for (c, marker) in cleaned.chars().zip(clause_breaks.chars()) {
        if c == ' ' {
            if !word.is_empty() {
                tokens.push(std::mem::take(&mut word));
            }
            if marker == '|' {
                tokens.push("|".to_owned());
            }
        } else {
            word.push(c);
        }
    }
    if !word.is_empty() {
        tokens.push(word);
    }
    let mut phrases: Vec<String> = Vec::new();
    for clause in tokens.split(|t| t == "|" || t == "and" || t == "then" || t == "or") {
        read_clause(clause, &mut phrases);
    }
    let mut unique = Vec::new();
    for phrase in phrases {
        if !unique.contains(&phrase) {
            unique.push(phrase);
        }
    }
    if unique.is_empty() {
        return Err(ConceptError::NoObjects { text: text.to_owned() });
    }
    Ok(unique)
}

/// Collects the object phrases of one clause.
fn read_clause(words: &[String], phrases: &mut Vec<String>) {
    let is = |list: &[&str], word: &str| list.contains(&word);
    let mut i = 0;
    let mut pending_of: Option<Vec<String>> = None;
    while i < words.len() {
        // Lead-in: adverbs, at most one verb with its particles, then determiners.
        while i < words.len() && is(ADVERBS, &words[i]) {
            i += 1;
        }
        if i < words.len() && is(VERBS, &words[i]) {
            i += 1;
            while i < words.len() && is(PARTICLES, &words[i]) {
                i += 1;
            }
        }
        while i < words.len() && is(DETERMINERS, &words[i]) {
            i += 1;
        }
        let mut phrase: Vec<String> = Vec::new();
        // A number ends the phrase (`the knob 90 degrees`): what follows is a measure.
        let is_number = |word: &str| word.chars().all(|c| c.is_ascii_digit());
        while i < words.len() && !is(PREPOSITIONS, &words[i]) && words[i] != "of" && !is_number(&words[i]) {
            phrase.push(words[i].clone());
            i += 1;
        }
        let of_follows = i < words.len() && words[i] == "of";
        if let Some(head) = pending_of.take() {
            phrase.extend(head);
        }
        if of_follows {
            pending_of = Some(phrase);
        } else {
            push_phrase(phrase, phrases);
        }
        i += 1; // the preposition
    }
    if let Some(phrase) = pending_of {
        push_phrase(phrase, phrases);
    }
}

fn push_phrase(phrase: Vec<String>, phrases: &mut Vec<String>) {
    let words: Vec<&str> = phrase
        .iter()
        .map(String::as_str)
        .filter(|w| !DETERMINERS.contains(w))
        .skip_while(|w| PRONOUNS.contains(w))
        .collect();
    let Some(head) = words.last() else { return };
    if NON_OBJECTS.contains(head) || (words.len() == 1 && VERBS.contains(head)) {
        return;
    }
    phrases.push(words.join(" "));
}

/// Turns a task into concept names, from the [`ConceptSource`], optionally caching LLM answers.
#[derive(Clone, Debug)]
pub struct ConceptExtractor {
    source: ConceptSource,
    cache_dir: Option<PathBuf>,
}

/// The file in the cache directory that holds LLM answers.
pub const CONCEPT_CACHE_FILE: &str = "concepts.json";

#[derive(Debug, Default, Serialize, Deserialize)]
struct ConceptCache {
    answers: Vec<LlmAnswer>,
}

impl ConceptExtractor {
    /// An extractor without a cache.
    pub fn new(source: ConceptSource) -> ConceptExtractor {
        ConceptExtractor { source, cache_dir: None }
    }

    /// Caches LLM answers in `dir/concepts.json` (the run directory): read when the same model
    /// was asked the same prompt before, written after each new answer.
    pub fn with_cache_dir(mut self, dir: impl Into<PathBuf>) -> ConceptExtractor {
        self.cache_dir = Some(dir.into());
        self
    }

    /// The source.
    pub fn source(&self) -> &ConceptSource {
        &self.source
    }

    /// The concepts of a registered task.
    pub fn for_task(&self, task: &TaskSpec) -> Result<Vec<String>, ConceptError> {
        match &self.source {
            ConceptSource::Registered => Ok(task.concept_names()),
            _ => self.for_description(task.description),
        }
    }

    /// The concepts of a free-text description. `Registered` uses a registered task whose
    /// description matches (case and surrounding space ignored), else the rules.
    pub fn for_description(&self, description: &str) -> Result<Vec<String>, ConceptError> {
        match &self.source {
            ConceptSource::Registered => {
                let wanted = description.trim().trim_end_matches('.').to_lowercase();
                match TaskSpec::all().iter().find(|t| t.description.to_lowercase() == wanted) {
                    Some(task) => Ok(task.concept_names()),
                    None => extract_object_phrases(description),
                }
            }
            ConceptSource::Rules => extract_object_phrases(description),
            ConceptSource::Llm(config) => self.ask_llm(config, description).map(|answer| answer.concepts),
        }
    }

    fn ask_llm(&self, config: &LlmConfig, description: &str) -> Result<LlmAnswer, ConceptError> {
        let prompt = concept_prompt(description);
        let Some(dir) = &self.cache_dir else {
            return LlmClient::new(config.clone()).ask(description);
        };
        let path = dir.join(CONCEPT_CACHE_FILE);
        let mut cache = read_cache(&path)?;
        if let Some(answer) = cache.answers.iter().find(|a| a.model == config.model && a.prompt == prompt) {
            tracing::info!(path = %path.display(), concepts = ?answer.concepts, "concepts read from the run's cache");
            return Ok(answer.clone());
        }
        let answer = LlmClient::new(config.clone()).ask(description)?;
        tracing::info!(model = %answer.model, concepts = ?answer.concepts, "concepts from the LLM");
        cache.answers.push(answer.clone());
        write_cache(&path, &cache)?;
        Ok(answer)
    }
}

fn read_cache(path: &Path) -> Result<ConceptCache, ConceptError> {
    match std::fs::read_to_string(path) {
        Ok(text) => serde_json::from_str(&text).map_err(|err| ConceptError::Cache {
            path: path.to_owned(),
            message: format!("not a concept cache ({err}); delete it to ask the LLM again"),
        }),
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => Ok(ConceptCache::default()),
        Err(err) => Err(ConceptError::Cache { path: path.to_owned(), message: err.to_string() }),
    }
}

/// Writes the cache atomically ([`crate::write_atomic`]), so a crash never leaves half a file.
fn write_cache(path: &Path, cache: &ConceptCache) -> Result<(), ConceptError> {
    let text = serde_json::to_string_pretty(cache).expect("the cache serializes");
    crate::write_atomic(path, text.as_bytes())
        .map_err(|err| ConceptError::Cache { path: path.to_owned(), message: err.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_prompt_is_the_papers() {
        assert_eq!(
            concept_prompt("Open the microwave door"),
            "Task description: \"Open the microwave door\". Give me a list of objects to interact with in order \
             to solve the task. Please return a Python list. Do not output anything else."
        );
    }

    #[test]
    fn lists_parse_robustly() {
        let cases: &[(&str, &[&str])] = &[
            (r#"["microwave door handle"]"#, &["microwave door handle"]),
            ("['knob', \"burner\"]", &["knob", "burner"]),
            ("```python\n['light switch']\n```", &["light switch"]),
            ("Here is the list: [\"cube\", ] Hope this helps! [\"x\"]", &["cube"]),
            (r#"['the cook\'s pan', "a \"b\""]"#, &["the cook's pan", "a \"b\""]),
            ("[slide cabinet, handle]", &["slide cabinet", "handle"]),
            ("[' spaced   out ', '']", &["spaced out"]),
        ];
        for (text, expected) in cases {
            assert_eq!(parse_python_list(text).unwrap(), *expected, "{text}");
        }
        for (text, needle) in [
            ("microwave", "no `[`"),
            ("[]", "names no object"),
            ("['a'", "not closed"),
            ("['a", "not closed"),
            ("[1, 2]", "not an object name"),
            ("[['a']]", "nested"),
            ("['a' 'b']", "unexpected"),
        ] {
            let err = parse_python_list(text).unwrap_err();
            assert!(err.contains(needle), "{text}: {err}");
        }
    }

    #[test]
    fn rules_read_the_task_descriptions() {
        let expected = [
            ("microwave", "microwave door"),
            ("knob", "top burner knob"),
            ("switch", "light switch"),
            ("cabinet", "slide cabinet"),
            ("lift", "cube"),
        ];
        for (id, phrase) in expected {
            let task = TaskSpec::get(id).unwrap();
            assert_eq!(extract_object_phrases(task.description).unwrap(), [phrase], "{id}");
        }
    }

    #[test]
    fn rules_read_free_text() {
        let cases: &[(&str, &[&str])] = &[
            ("Pick up the red block and put it in the bowl.", &["red block", "bowl"]),
            ("Please grab the handle of the drawer, then pull it open", &["drawer handle"]),
            ("Turn the knob 90 degrees to the left", &["knob"]),
            ("Use the spatula to flip the egg", &["spatula", "egg"]),
            ("Put the cup into the sink and the cup on the rack", &["cup", "sink", "rack"]),
        ];
        for (text, expected) in cases {
            assert_eq!(extract_object_phrases(text).unwrap(), *expected, "{text}");
        }
        assert!(matches!(extract_object_phrases("Turn it to the left."), Err(ConceptError::NoObjects { .. })));
    }

    #[test]
    fn registered_source_prefers_the_registry() {
        let extractor = ConceptExtractor::new(ConceptSource::Registered);
        assert_eq!(extractor.for_description("open the microwave door.").unwrap(), ["microwave door handle"]);
        assert_eq!(extractor.for_description("Lift the bowl").unwrap(), ["bowl"]);
        let rules = ConceptExtractor::new("rules".parse().unwrap());
        assert_eq!(rules.for_task(TaskSpec::get("switch").unwrap()).unwrap(), ["light switch"]);
        assert!(matches!("gpt".parse::<ConceptSource>(), Err(ConceptError::UnknownSource(_))));
    }

    #[test]
    fn loopback_urls_are_recognised() {
        for url in ["http://127.0.0.1:8000/v1", "http://localhost/v1", "http://[::1]:9/v1", "http://u:p@127.0.0.2:1"] {
            assert!(is_loopback_url(url), "{url}");
        }
        for url in ["http://10.0.0.1:8000/v1", "https://api.openai.com/v1", "http://localhost.example.com/"] {
            assert!(!is_loopback_url(url), "{url}");
        }
    }

    #[test]
    fn endpoints_gain_the_chat_completions_path_once() {
        let mut config = LlmConfig { url: "http://localhost:1/v1/".into(), ..LlmConfig::default() };
        assert_eq!(config.endpoint(), "http://localhost:1/v1/chat/completions");
        config.url = "http://localhost:1/v1/chat/completions".into();
        assert_eq!(config.endpoint(), "http://localhost:1/v1/chat/completions");
    }

    #[test]
    fn https_needs_the_feature_and_keys_need_their_variable() {
        if !cfg!(feature = "https") {
            let client = LlmClient::new(LlmConfig { url: "https://api.openai.com/v1".into(), ..LlmConfig::default() });
            assert!(matches!(client.ask("x"), Err(ConceptError::HttpsDisabled { .. })));
        }
        let client =
            LlmClient::new(LlmConfig { api_key_env: Some("CDE_TEST_SURELY_UNSET_KEY".into()), ..LlmConfig::default() });
        let err = client.ask("x").unwrap_err();
        assert!(err.to_string().contains("`CDE_TEST_SURELY_UNSET_KEY` is not set"), "{err}");
    }
}
