//! The LLM concept client against a real loopback HTTP server started by each test: good,
//! malformed, slow and failing replies, retries, and the run-directory cache.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use cde_core::{ConceptError, ConceptExtractor, ConceptSource, LlmClient, LlmConfig, TaskSpec, concept_prompt};

/// What the server sends for one request.
#[derive(Clone)]
struct Reply {
    status: u16,
    body: String,
    delay: Duration,
}

impl Reply {
    fn ok(body: String) -> Reply {
        Reply { status: 200, body, delay: Duration::ZERO }
    }

    fn status(status: u16) -> Reply {
        Reply { status, body: format!("{{\"error\": \"scripted {status}\"}}"), delay: Duration::ZERO }
    }
}

/// A request the server received: its header lines and body.
#[derive(Clone, Debug)]
struct Received {
    headers: Vec<String>,
    body: String,
}

/// The longest a test server waits for a connection before it gives up (tests never hang on it).
const SERVER_DEADLINE: Duration = Duration::from_secs(20);

/// Serves `replies` in order, one per connection, on 127.0.0.1; returns the base URL and the log.
fn serve(replies: Vec<Reply>) -> (String, Arc<Mutex<Vec<Received>>>) {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
    let url = format!("http://{}/v1", listener.local_addr().unwrap());
    listener.set_nonblocking(true).unwrap();
    let log = Arc::new(Mutex::new(Vec::new()));
    let server_log = Arc::clone(&log);
    thread::spawn(move || {
        let deadline = Instant::now() + SERVER_DEADLINE;
        for reply in replies {
            let stream = loop {
                match listener.accept() {
                    Ok((stream, _)) => break stream,
                    Err(_) if Instant::now() < deadline => thread::sleep(Duration::from_millis(5)),
                    Err(_) => return,
                }
            };
            answer(stream, &reply, &server_log);
        }
    });
    (url, log)
}

/// Reads one request, logs it (before replying, so a test that has its answer sees it logged),
/// then sends `reply`.
fn answer(stream: TcpStream, reply: &Reply, log: &Mutex<Vec<Received>>) -> Option<()> {
    stream.set_nonblocking(false).ok()?;
    stream.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    let mut reader = BufReader::new(stream.try_clone().ok()?);
    let mut headers = Vec::new();
    loop {
        let mut line = String::new();
        reader.read_line(&mut line).ok()?;
        let line = line.trim_end().to_owned();
        if line.is_empty() {
            break;
        }
        headers.push(line);
    }
    let length = headers
        .iter()
        .find_map(|h| h.to_ascii_lowercase().strip_prefix("content-length:").map(|v| v.trim().parse::<usize>()))
        .and_then(Result::ok)
        .unwrap_or(0);
    let mut body = vec![0; length];
    reader.read_exact(&mut body).ok()?;
    log.lock().unwrap().push(Received { headers, body: String::from_utf8_lossy(&body).into_owned() });
    thread::sleep(reply.delay);
    let response = format!(
        "HTTP/1.1 {} Scripted\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{}",
        reply.status,
        reply.body.len(),
        reply.body
    );
    let mut stream = stream;
    let _ = stream.write_all(response.as_bytes());
    Some(())
}

/// A chat-completions response whose assistant message is `content`.
fn completion(content: &str) -> String {
    serde_json::json!({
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}],
    })
    .to_string()
}

fn config(url: &str) -> LlmConfig {
    LlmConfig {
        url: url.to_owned(),
        model: "test-model".to_owned(),
        api_key_env: None,
        timeout_s: 5.0,
        max_attempts: 3,
        retry_backoff_s: 0.02,
    }
}

#[test]
fn a_good_reply_is_parsed_and_the_papers_prompt_is_sent() {
    let (url, log) = serve(vec![Reply::ok(completion("```python\n[\"microwave door handle\"]\n```"))]);
    // PATH is set in every test environment, so the key is known without touching the env.
    let client = LlmClient::new(LlmConfig { api_key_env: Some("PATH".into()), ..config(&url) });
    let answer = client.ask("Open the microwave door").unwrap();
    assert_eq!(answer.concepts, ["microwave door handle"]);
    assert_eq!(answer.reply, "```python\n[\"microwave door handle\"]\n```");

    let log = log.lock().unwrap();
    assert_eq!(log.len(), 1);
    assert!(log[0].headers[0].starts_with("POST /v1/chat/completions "), "{:?}", log[0].headers);
    let bearer = format!("authorization: bearer {}", std::env::var("PATH").unwrap()).to_ascii_lowercase();
    assert!(log[0].headers.iter().any(|h| h.to_ascii_lowercase() == bearer), "no bearer key sent");
    let request: serde_json::Value = serde_json::from_str(&log[0].body).unwrap();
    assert_eq!(request["model"], "test-model");
    assert_eq!(request["messages"][0]["role"], "user");
    assert_eq!(request["messages"][0]["content"], concept_prompt("Open the microwave door"));
}

#[test]
fn malformed_replies_are_clear_errors_without_retries() {
    for (body, needle) in [
        ("this is not json".to_owned(), "body is not JSON"),
        ("{\"choices\": []}".to_owned(), "choices[0].message.content"),
        (completion("You should open the door."), "no `[`"),
        (completion("[\"unclosed"), "not closed"),
    ] {
        let (url, log) = serve(vec![Reply::ok(body.clone()), Reply::ok(completion("['second']"))]);
        let err = LlmClient::new(config(&url)).ask("Open the microwave door").unwrap_err();
        assert!(matches!(err, ConceptError::MalformedReply { .. }), "{body}: {err:?}");
        assert!(err.to_string().contains(needle), "{body}: {err}");
        assert_eq!(log.lock().unwrap().len(), 1, "a malformed reply is not retried");
    }
}

#[test]
fn a_slow_reply_times_out_on_every_attempt_and_never_hangs() {
    // The delay is 100x the client's timeout, so the bound below tells "gave up" from "waited"
    // however slow or loaded the machine is (it checks behaviour, not speed).
    let slow = Reply { delay: Duration::from_secs(30), ..Reply::ok(completion("['late']")) };
    let (url, _log) = serve(vec![slow.clone(), slow]);
    let client = LlmClient::new(LlmConfig { timeout_s: 0.3, max_attempts: 2, ..config(&url) });
    let started = Instant::now();
    let err = client.ask("Lift the cube").unwrap_err();
    assert!(matches!(err, ConceptError::Timeout { attempts: 2, .. }), "{err:?}");
    assert!(err.to_string().contains("timed out"), "{err}");
    // Both attempts gave up long before the server's 30 s delay ended.
    assert!(started.elapsed() < Duration::from_secs(15), "{:?}", started.elapsed());
}

#[test]
fn server_errors_are_retried_then_succeed() {
    let (url, log) = serve(vec![Reply::status(500), Reply::status(503), Reply::ok(completion("['cube']"))]);
    let answer = LlmClient::new(config(&url)).ask("Lift the cube").unwrap();
    assert_eq!(answer.concepts, ["cube"]);
    assert_eq!(log.lock().unwrap().len(), 3);
}

#[test]
fn persistent_server_errors_end_in_a_status_error() {
    let (url, log) = serve(vec![Reply::status(500); 3]);
    let err = LlmClient::new(config(&url)).ask("Lift the cube").unwrap_err();
    assert!(matches!(err, ConceptError::Status { status: 500, attempts: 3, .. }), "{err:?}");
    assert!(err.to_string().contains("HTTP 500") && err.to_string().contains("scripted 500"), "{err}");
    assert_eq!(log.lock().unwrap().len(), 3);
}

#[test]
fn client_errors_are_not_retried() {
    let (url, log) = serve(vec![Reply::status(401), Reply::ok(completion("['cube']"))]);
    let err = LlmClient::new(config(&url)).ask("Lift the cube").unwrap_err();
    assert!(matches!(err, ConceptError::Status { status: 401, attempts: 1, .. }), "{err:?}");
    assert_eq!(log.lock().unwrap().len(), 1);
}

#[test]
fn a_refused_connection_is_a_transport_error() {
    let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let client = LlmClient::new(LlmConfig { max_attempts: 2, ..config(&format!("http://127.0.0.1:{port}/v1")) });
    let err = client.ask("Lift the cube").unwrap_err();
    assert!(matches!(err, ConceptError::Transport { attempts: 2, .. }), "{err:?}");
}

#[test]
fn answers_are_cached_in_the_run_directory() {
    let run_dir = tempfile::tempdir().unwrap();
    let task = TaskSpec::get("switch").unwrap();
    let (url, log) = serve(vec![Reply::ok(completion("['light switch', 'switch lever']"))]);
    let extractor = ConceptExtractor::new(ConceptSource::Llm(config(&url))).with_cache_dir(run_dir.path());
    assert_eq!(extractor.for_task(task).unwrap(), ["light switch", "switch lever"]);

    // The server has answered its only reply and is gone: a second run must read the cache.
    let again = ConceptExtractor::new(ConceptSource::Llm(config(&url))).with_cache_dir(run_dir.path());
    assert_eq!(again.for_task(task).unwrap(), ["light switch", "switch lever"]);
    assert_eq!(log.lock().unwrap().len(), 1);

    let cache: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.path().join("concepts.json")).unwrap()).unwrap();
    assert_eq!(cache["answers"][0]["prompt"], concept_prompt(task.description));
    assert_eq!(cache["answers"][0]["model"], "test-model");
    assert_eq!(cache["answers"][0]["reply"], "['light switch', 'switch lever']");

    // Another model is another question: it is asked, and both answers are kept.
    let (url, log) = serve(vec![Reply::ok(completion("['switch']"))]);
    let other = LlmConfig { model: "other-model".into(), ..config(&url) };
    let extractor = ConceptExtractor::new(ConceptSource::Llm(other)).with_cache_dir(run_dir.path());
    assert_eq!(extractor.for_task(task).unwrap(), ["switch"]);
    assert_eq!(log.lock().unwrap().len(), 1);
    let cache = std::fs::read_to_string(run_dir.path().join("concepts.json")).unwrap();
    assert_eq!(serde_json::from_str::<serde_json::Value>(&cache).unwrap()["answers"].as_array().unwrap().len(), 2);
}

#[test]
fn a_corrupt_cache_is_an_error_naming_the_file() {
    let run_dir = tempfile::tempdir().unwrap();
    std::fs::write(run_dir.path().join("concepts.json"), "{ not json").unwrap();
    let extractor =
        ConceptExtractor::new(ConceptSource::Llm(config("http://127.0.0.1:9/v1"))).with_cache_dir(run_dir.path());
    let err = extractor.for_description("Lift the cube").unwrap_err();
    assert!(matches!(err, ConceptError::Cache { .. }), "{err:?}");
    assert!(err.to_string().contains("concepts.json") && err.to_string().contains("delete it"), "{err}");
}
