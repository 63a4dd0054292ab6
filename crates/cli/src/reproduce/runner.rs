//! The job runner of `reproduce`: each job is an ordinary command line of the cinedrone
//! binary, run as a child process with its output in a log file, on a few workers at once.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result, bail};

/// One job: a command line of this binary and where its output lands.
#[derive(Clone, Debug)]
pub struct Job {
    /// Short name for the progress bar and errors.
    pub name: String,
    /// Arguments after the program name.
    pub args: Vec<String>,
    /// The output: a run directory (train) or a file (the others).
    pub out: PathBuf,
    /// A train job's output is a directory, finished when it holds `.done`.
    pub is_dir: bool,
}

impl Job {
    /// Whether its output is there (a finished run).
    pub fn done(&self) -> bool {
        if self.is_dir { self.out.join(".done").is_file() } else { self.out.is_file() }
    }
}

/// Runs `jobs` (those not done) on `n` workers, each a child process of the cinedrone binary
/// `exe` whose output goes to a log file beside the job's output. Returns how many ran.
pub fn run_jobs(exe: &Path, jobs: &[Job], n: usize, logs: &Path, pb: &indicatif::ProgressBar) -> Result<usize> {
    let todo: VecDeque<Job> = jobs.iter().filter(|j| !j.done()).cloned().collect();
    let ran = todo.len();
    pb.inc((jobs.len() - ran) as u64);
    let queue = Arc::new(Mutex::new(todo));
    let errors: Arc<Mutex<Vec<String>>> = Arc::default();
    std::fs::create_dir_all(logs).with_context(|| format!("{}: creating the log directory", logs.display()))?;
    std::thread::scope(|scope| {
        for _ in 0..n.max(1) {
            let (queue, errors) = (queue.clone(), errors.clone());
            scope.spawn(move || {
                loop {
                    let Some(job) = queue.lock().expect("queue lock").pop_front() else { break };
                    pb.set_message(job.name.clone());
                    let log = logs.join(format!("{}.log", job.out.file_name().and_then(|f| f.to_str()).unwrap_or("job")));
                    let result = run_one(exe, &job, &log);
                    if let Err(e) = result {
                        errors.lock().expect("errors lock").push(format!("{}: {e:#} (log: {})", job.name, log.display()));
                    }
                    pb.inc(1);
                }
            });
        }
    });
    let errors = errors.lock().expect("errors lock");
    if !errors.is_empty() {
        bail!("{} job(s) failed: {}", errors.len(), errors.join("; "));
    }
    Ok(ran)
}

fn run_one(exe: &Path, job: &Job, log: &Path) -> Result<()> {
    if let Some(parent) = job.out.parent() {
        std::fs::create_dir_all(parent).with_context(|| format!("{}: creating", parent.display()))?;
    }
    let mut args = job.args.clone();
    // A training interrupted earlier continues from its checkpoint (same final model).
    if job.is_dir && job.out.join("checkpoint.bin").is_file() {
        args.push("--resume".into());
    }
    let file = std::fs::File::create(log).with_context(|| format!("{}: creating the log", log.display()))?;
    let err = file.try_clone()?;
    let status = Command::new(exe).args(&args).stdout(file).stderr(err).env("NO_COLOR", "1").status().with_context(|| format!("starting {}", exe.display()))?;
    if !status.success() {
        let tail = std::fs::read_to_string(log).unwrap_or_default();
        let last = tail.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").to_string();
        bail!("exit {}: {last}", status.code().unwrap_or(-1));
    }
    if job.is_dir {
        cinedrone_world::file::atomic_write(&job.out.join(".done"), |w| std::io::Write::write_all(w, job.args.join(" ").as_bytes()))?;
    }
    Ok(())
}
