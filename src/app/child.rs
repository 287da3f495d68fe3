//! Work run in a child process of this binary, bounded in memory and CPU time
//! (docs/security.md): what a job or a user's model might need more of than the server can
//! give fails there, and the server goes on.
//!
//! The child is this binary with a hidden subcommand (`probe-policy`, `job-child`), started
//! with `RLIMIT_DATA` (the heap and every private writable mapping: what an allocation
//! takes) and, where set, `RLIMIT_CPU`. An allocation past the limit fails in the child,
//! which aborts; a child that runs past its CPU time is killed by the kernel; a child past
//! its wall-clock backstop is killed by the parent. The parent reads its answer from its
//! standard output and keeps the tail of its standard error to say why it ended.

use std::path::PathBuf;
use std::process::Stdio;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::io::{AsyncBufRead, AsyncBufReadExt, AsyncWriteExt, BufReader};

/// Bounds on a child process.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// `RLIMIT_DATA` [bytes].
    pub memory_bytes: u64,
    /// `RLIMIT_CPU` [s] (none: unbounded).
    pub cpu_seconds: Option<u64>,
    /// Killed by the parent after this long (none: never).
    pub wall: Option<Duration>,
}

/// MiB in bytes.
pub const MIB: u64 = 1 << 20;

impl Limits {
    /// A training job's child: `service.job_memory_mib`, no time limit.
    pub fn job(config: &crate::config::Config) -> Self {
        Self { memory_bytes: config.service.job_memory_mib * MIB, cpu_seconds: None, wall: None }
    }

    /// The probe of a user's model: `service.policy_probe`, with a wall-clock backstop beside
    /// the CPU time, for a child that waits instead of working.
    pub fn probe(config: &crate::config::Config) -> Self {
        let p = config.service.policy_probe;
        Self {
            memory_bytes: p.memory_mib * MIB,
            cpu_seconds: Some(p.cpu_s),
            wall: Some(Duration::from_secs(10 * p.cpu_s + 20)),
        }
    }
}

/// The binary children run: `CYCLESAFE_BIN` when set; this process's own executable when it
/// is `cyclesafe`; else a `cyclesafe` beside it or one folder up (a test harness in
/// `target/<profile>/deps/`), else this executable.
pub fn binary() -> PathBuf {
    if let Some(p) = std::env::var_os("CYCLESAFE_BIN") {
        return p.into();
    }
    let Ok(exe) = std::env::current_exe() else { return "/proc/self/exe".into() };
    if exe.file_stem().is_some_and(|s| s == "cyclesafe") {
        // The running binary, even if the file was replaced since it started.
        return "/proc/self/exe".into();
    }
    exe.ancestors().skip(1).take(2).map(|d| d.join("cyclesafe")).find(|p| p.is_file()).unwrap_or(exe)
}

/// Why a child gave no answer.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ChildError {
    /// It allocated past its memory limit.
    #[error("it needed more memory than its limit of {} MiB{hint}", limit / MIB)]
    OutOfMemory {
        /// The limit [bytes].
        limit: u64,
        /// Which setting raises it.
        hint: String,
    },
    /// It ran past its CPU time or wall-clock limit.
    #[error("it ran past its time limit ({0})")]
    OutOfTime(String),
    /// It panicked: a failure of the work itself, which another try repeats.
    #[error("its process panicked{tail}")]
    Panicked {
        /// The last lines it wrote to standard error.
        tail: String,
    },
    /// It ended otherwise without an answer (killed, crashed).
    #[error("its process ended without an answer ({status}){tail}")]
    Died {
        /// How it ended.
        status: String,
        /// The last lines it wrote to standard error, if any.
        tail: String,
    },
    /// It could not be started or talked to.
    #[error("cannot run a child process of {binary}: {message}")]
    Spawn {
        /// The binary.
        binary: String,
        /// What failed.
        message: String,
    },
}

/// A child of [`binary`] running `args` under `limits`, its three streams piped.
fn spawn(args: &[&str], limits: Limits) -> Result<tokio::process::Child, ChildError> {
    let binary = binary();
    let mut command = tokio::process::Command::new(&binary);
    command.args(args).stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped()).kill_on_drop(true);
    let (memory, cpu) = (limits.memory_bytes, limits.cpu_seconds);
    // Made before the fork: the closure below may not allocate.
    let oom_path = c"/proc/self/oom_score_adj";
    // SAFETY: between fork and exec the closure calls only setrlimit(2), prctl(2), open(2),
    // write(2), close(2) and signal(2), which are async-signal-safe, on values made before the
    // fork; it allocates nothing.
    unsafe {
        command.pre_exec(move || {
            let set = |resource, soft: u64, hard: u64| {
                let limit = libc::rlimit { rlim_cur: soft, rlim_max: hard };
                if libc::setrlimit(resource, &limit) == 0 { Ok(()) } else { Err(std::io::Error::last_os_error()) }
            };
            set(libc::RLIMIT_DATA, memory, memory)?;
            // No core dump the size of its memory, however it ends.
            set(libc::RLIMIT_CORE, 0, 0)?;
            // Dies with its parent (a server killed outright leaves no job running), and is
            // the one the kernel's OOM killer takes first.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong, 0, 0, 0);
            let fd = libc::open(oom_path.as_ptr(), libc::O_WRONLY);
            if fd >= 0 {
                libc::write(fd, b"1000".as_ptr().cast(), 4);
                libc::close(fd);
            }
            // The parent tells it when to stop: a Ctrl-C or a SIGTERM sent to the whole
            // process group (a terminal, systemd) is the parent's to handle.
            libc::signal(libc::SIGINT, libc::SIG_IGN);
            libc::signal(libc::SIGTERM, libc::SIG_IGN);
            if let Some(s) = cpu {
                // SIGXCPU at the soft limit, SIGKILL a second later.
                set(libc::RLIMIT_CPU, s, s + 1)?;
            }
            Ok(())
        });
    }
    command.spawn().map_err(|e| ChildError::Spawn { binary: binary.display().to_string(), message: e.to_string() })
}

/// The last lines a child wrote to standard error, forwarded to this process's as they come.
#[derive(Default)]
struct Tail(std::collections::VecDeque<String>);

impl Tail {
    const LINES: usize = 12;

    fn push(&mut self, line: String) {
        if self.0.len() == Self::LINES {
            self.0.pop_front();
        }
        self.0.push_back(line);
    }

    fn text(&self) -> String {
        self.0.iter().map(String::as_str).collect::<Vec<_>>().join("\n")
    }
}

/// The longest line read from a child [bytes]; the rest of a longer one is dropped.
const MAX_LINE: usize = 1 << 20;

/// The next line of `reader` without its line end, at most `max` bytes of it kept (the rest
/// read and dropped); `None` at the end.
async fn bounded_line<R: AsyncBufRead + Unpin>(reader: &mut R, max: usize) -> std::io::Result<Option<String>> {
    let mut line = Vec::new();
    let mut any = false;
    loop {
        let buf = reader.fill_buf().await?;
        if buf.is_empty() {
            return Ok(any.then(|| String::from_utf8_lossy(&line).into_owned()));
        }
        any = true;
        let (part, done) = match buf.iter().position(|&b| b == b'\n') {
            Some(i) => (&buf[..i], Some(i + 1)),
            None => (buf, None),
        };
        let room = max.saturating_sub(line.len());
        line.extend_from_slice(&part[..part.len().min(room)]);
        let used = done.unwrap_or(buf.len());
        reader.consume(used);
        if done.is_some() {
            return Ok(Some(String::from_utf8_lossy(&line).into_owned()));
        }
    }
}

/// Forwards a child's standard error to this process's (each line cut to 2000 characters),
/// keeping its tail.
fn forward_stderr(stderr: tokio::process::ChildStderr) -> tokio::task::JoinHandle<Tail> {
    tokio::spawn(async move {
        let mut reader = BufReader::new(stderr);
        let mut tail = Tail::default();
        while let Ok(Some(line)) = bounded_line(&mut reader, 8192).await {
            let line: String = line.chars().take(2000).collect();
            eprintln!("{line}");
            tail.push(line.chars().take(400).collect());
        }
        tail
    })
}

/// Why a child that gave no answer ended, from its exit status and its standard error.
fn ended(status: std::process::ExitStatus, tail: &Tail, limits: Limits, hint: &str) -> ChildError {
    use std::os::unix::process::ExitStatusExt as _;
    let text = tail.text();
    // What Rust says when an allocation fails (an abort), or a fallible one (an error).
    if text.contains("memory allocation of") || text.contains("out of memory") {
        return ChildError::OutOfMemory { limit: limits.memory_bytes, hint: hint.to_owned() };
    }
    // Rust's exit code for a panic that ended the process.
    if status.code() == Some(101) {
        return ChildError::Panicked { tail: if text.is_empty() { String::new() } else { format!(": {text}") } };
    }
    match status.signal() {
        Some(libc::SIGXCPU) => ChildError::OutOfTime(format!("{} s of CPU time", limits.cpu_seconds.unwrap_or(0))),
        Some(libc::SIGKILL) if limits.cpu_seconds.is_some() => {
            ChildError::OutOfTime(format!("{} s of CPU time, or killed", limits.cpu_seconds.unwrap_or(0)))
        }
        _ => ChildError::Died {
            status: status.to_string(),
            tail: if text.is_empty() { String::new() } else { format!("; it said: {text}") },
        },
    }
}

/// Probes a user's policy model in a child (`cyclesafe probe-policy`): loads it with ONNX
/// Runtime and runs the contract's probes (batches of one and three observations, answers
/// finite and `[n, actions]`), within `limits`. `Ok(Err(reason))` when the model breaks the
/// contract; `Err` when the child ran out of bounds or died.
pub async fn probe_policy(bytes: &[u8], actions: usize, limits: Limits) -> Result<Result<(), String>, ChildError> {
    let actions = actions.to_string();
    let mut child = spawn(&["probe-policy", "--actions", &actions], limits)?;
    let stderr = forward_stderr(child.stderr.take().expect("piped"));
    let mut stdin = child.stdin.take().expect("piped");
    let mut stdout = child.stdout.take().expect("piped");
    let talk = async {
        // A child that dies early closes its input: its end says why, not the broken pipe.
        let _ = stdin.write_all(bytes).await;
        drop(stdin);
        let mut answer = String::new();
        let _ = tokio::io::AsyncReadExt::read_to_string(
            &mut tokio::io::AsyncReadExt::take(&mut stdout, 64 * 1024),
            &mut answer,
        )
        .await;
        let status = child.wait().await;
        (answer, status)
    };
    let (answer, status) = match limits.wall {
        Some(wall) => match tokio::time::timeout(wall, talk).await {
            Ok(done) => done,
            Err(_) => return Err(ChildError::OutOfTime(format!("{:.0} s of wall-clock time", wall.as_secs_f64()))),
        },
        None => talk.await,
    };
    let status =
        status.map_err(|e| ChildError::Spawn { binary: binary().display().to_string(), message: e.to_string() })?;
    let tail = stderr.await.unwrap_or_default();
    match serde_json::from_str::<ProbeAnswer>(answer.trim()) {
        Ok(ProbeAnswer::Meets) => Ok(Ok(())),
        Ok(ProbeAnswer::Breaks(reason)) => Ok(Err(reason)),
        Err(_) => Err(ended(status, &tail, limits, " (service.policy_probe.memory_mib)")),
    }
}

/// What `cyclesafe probe-policy` answers on its standard output.
#[derive(Debug, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProbeAnswer {
    /// The model meets the contract.
    Meets,
    /// It does not: why.
    Breaks(String),
}

/// `cyclesafe probe-policy`: the child side of [`probe_policy`].
pub fn probe_policy_child(actions: usize) -> anyhow::Result<()> {
    use std::io::Read as _;
    let mut bytes = Vec::new();
    std::io::stdin().lock().take(super::custom_policy::MAX_BYTES + 1).read_to_end(&mut bytes)?;
    let answer = match crate::onnx::OnnxMlp::with_contract(
        &bytes,
        super::custom_policy::INPUT,
        crate::nav::env::OBSERVATION,
        actions,
    ) {
        Ok(_) => ProbeAnswer::Meets,
        Err(e) => ProbeAnswer::Breaks(e.to_string()),
    };
    println!("{}", serde_json::to_string(&answer)?);
    Ok(())
}

/// One line a job's child writes.
#[derive(Debug, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ChildLine {
    /// Progress in [0, 1] and what it is doing.
    Progress(f64, String),
    /// Finished with this result.
    Done(serde_json::Value),
    /// Stopped at a safe point when asked; nothing half-made was written.
    Stopped,
    /// Failed with this error.
    Failed(String),
}

/// How a job's child ended, when it answered.
#[derive(Debug, PartialEq)]
pub enum ChildEnd {
    /// With a result.
    Done(serde_json::Value),
    /// Stopped when asked.
    Stopped,
    /// With an error of the work itself.
    Failed(String),
}

/// Runs a job's work in a child (`cyclesafe job-child`): writes `request` as one line, then
/// relays each progress line to `progress`, and writes `stop` as soon as `stopping` says so
/// (looked at every 100 ms and after every progress line).
pub async fn run_job<F, Fut>(
    request: &serde_json::Value,
    limits: Limits,
    mut progress: F,
    stopping: impl Fn() -> bool,
) -> Result<ChildEnd, ChildError>
where
    F: FnMut(f64, String) -> Fut,
    Fut: std::future::Future<Output = ()>,
{
    let mut child = spawn(&["job-child"], limits)?;
    let stderr = forward_stderr(child.stderr.take().expect("piped"));
    let mut stdin = child.stdin.take().expect("piped");
    let mut lines = BufReader::new(child.stdout.take().expect("piped"));
    let mut line = request.to_string();
    line.push('\n');
    let _ = stdin.write_all(line.as_bytes()).await;
    let (mut end, mut asked_to_stop) = (None, false);
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    loop {
        let text = tokio::select! {
            next = bounded_line(&mut lines, MAX_LINE) => match next {
                Ok(Some(text)) => Some(text),
                _ => None,
            },
            _ = tick.tick() => {
                if !asked_to_stop && stopping() {
                    asked_to_stop = true;
                    let _ = stdin.write_all(b"stop\n").await;
                }
                continue;
            }
        };
        let Some(text) = text else { break };
        match serde_json::from_str::<ChildLine>(&text) {
            Ok(ChildLine::Progress(p, message)) => progress(p, message).await,
            Ok(ChildLine::Done(v)) => end = Some(ChildEnd::Done(v)),
            Ok(ChildLine::Stopped) => end = Some(ChildEnd::Stopped),
            Ok(ChildLine::Failed(e)) => end = Some(ChildEnd::Failed(e)),
            Err(_) => {
                tracing::warn!("a job's child wrote an unexpected line: {}", text.chars().take(200).collect::<String>())
            }
        }
        if !asked_to_stop && stopping() {
            asked_to_stop = true;
            let _ = stdin.write_all(b"stop\n").await;
        }
    }
    drop(stdin);
    let status = child
        .wait()
        .await
        .map_err(|e| ChildError::Spawn { binary: binary().display().to_string(), message: e.to_string() })?;
    let tail = stderr.await.unwrap_or_default();
    end.ok_or_else(|| ended(status, &tail, limits, " (service.job_memory_mib)"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_child_that_allocates_past_its_limit_is_said_to_have_run_out_of_memory() {
        let tail = Tail(["memory allocation of 24576 bytes failed".to_owned()].into());
        let status = std::os::unix::process::ExitStatusExt::from_raw(libc::SIGABRT);
        let limits = Limits { memory_bytes: 32 * MIB, cpu_seconds: None, wall: None };
        let e = ended(status, &tail, limits, " (x)");
        assert_eq!(e.to_string(), "it needed more memory than its limit of 32 MiB (x)");
        let killed =
            ended(std::os::unix::process::ExitStatusExt::from_raw(libc::SIGXCPU), &Tail::default(), limits, "");
        assert!(matches!(killed, ChildError::OutOfTime(_)), "{killed}");
    }
}
