//! Harness for end-to-end tests that start the real delayguard processes.
//!
//! - [`TestDomain`]: a unique iceoryx2 domain and a scratch directory per test. Its `Drop`
//!   kills every process spawned in it and removes the domain's shared memory, also when the
//!   test panics.
//! - [`binary`]: the path of a workspace binary, built on first use with the same cargo and
//!   profile as the running test. `cargo test` only builds the binaries of the package under
//!   test, and these tests live in their own package, so `cargo test --workspace` on a clean
//!   target would otherwise find nothing to start. All workspace binaries are built in one
//!   cargo call with the feature set `cargo test --workspace` resolves, so under that command
//!   the binaries it already built are reused, not compiled a second time (see [`binary`]).
//! - [`Proc`]: a spawned child with its stdout and stderr in files, signals, and a `Drop` that
//!   kills it.
//!
//! Tests built on this assert only what holds on a loaded two-core machine: generous time
//! windows, plant time stamps rather than wall time.

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use ipc_schema::transport::DomainNode;
use ipc_schema::Domain;

/// The workspace root (the parent of this crate).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests crate lives in the workspace")
        .to_path_buf()
}

/// The cargo profile the running test was built with, from its location
/// (`<target>/<profile dir>/deps/<test>`): `debug` is the `dev` profile.
fn current_profile() -> String {
    let exe = std::env::current_exe().expect("current test executable");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .and_then(Path::file_name)
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "debug".into());
    match dir.as_str() {
        "debug" => "dev".into(),
        other => other.into(),
    }
}

fn cargo() -> PathBuf {
    std::env::var_os("CARGO")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("cargo"))
}

/// Builds the workspace's binaries (once per test process; cargo's own lock serialises
/// builds across processes) and returns the executable of `bin` in package `package`.
///
/// One call builds every workspace binary (`--workspace --bins`), so a test process needing
/// the plant, the guard and the policy pays one cargo start, and `--examples` (the workspace
/// has none) makes cargo resolve features with the dev-dependencies, exactly as
/// `cargo test --workspace` does. Without it cargo unifies features over the normal
/// dependencies only (proptest and criterion enable more features of shared crates), and every
/// workspace crate would be compiled a second time, in a second feature set, under
/// `cargo test --workspace`. Under `cargo test -p delayguard-tests` (a narrower feature set
/// for the test itself) the binaries are still built in the workspace's set, so a later
/// `cargo test --workspace` reuses them too.
///
/// Panics with cargo's output if the build fails or names no such executable.
pub fn binary(package: &str, bin: &str) -> PathBuf {
    static BUILT: OnceLock<Mutex<Option<Executables>>> = OnceLock::new();
    let built = BUILT.get_or_init(|| Mutex::new(None));
    // Held during the build: parallel tests wait for the first one instead of racing it.
    let mut built = built.lock().unwrap_or_else(|p| p.into_inner());
    let executables = built.get_or_insert_with(build_all);
    let key = (package.to_owned(), bin.to_owned());
    match executables.get(&key) {
        Some(p) => p.clone(),
        None => panic!(
            "cargo built no binary {bin} in package {package}; built: {:?}",
            executables.keys().collect::<Vec<_>>()
        ),
    }
}

/// Executables by (package, binary name).
type Executables = HashMap<(String, String), PathBuf>;

fn build_all() -> Executables {
    let profile = current_profile();
    let mut cmd = Command::new(cargo());
    cmd.current_dir(workspace_root())
        .args([
            "build",
            "--workspace",
            "--bins",
            "--examples",
            "--profile",
            &profile,
        ])
        .args(["--message-format", "json-render-diagnostics"])
        // A jobserver handed to the test process is not ours to pass on.
        .env_remove("CARGO_MAKEFLAGS")
        .env_remove("MAKEFLAGS")
        .env_remove("MFLAGS")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if let Ok(dir) = std::env::var("CARGO_TARGET_DIR") {
        cmd.args(["--target-dir", &dir]);
    }
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("running {:?} to build the binaries: {e}", cargo()));
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        panic!(
            "building the workspace binaries (profile {profile}) failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // The executables are named in cargo's artifact messages; this holds for any target dir,
    // profile or target triple.
    let mut executables = HashMap::new();
    for line in stdout.lines() {
        let Ok(msg) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if msg["reason"] != "compiler-artifact" {
            continue;
        }
        let (Some(exe), Some(name)) = (msg["executable"].as_str(), msg["target"]["name"].as_str())
        else {
            continue;
        };
        let Some(package) = msg["package_id"].as_str().map(package_name) else {
            continue;
        };
        executables.insert((package, name.to_owned()), PathBuf::from(exe));
    }
    executables
}

/// The package name in a cargo package id: `path+file:///dir/guard#0.1.0` names the package
/// by its directory, `path+file:///dir/tests#delayguard-tests@0.1.0` (directory and package
/// named differently) after the `#`.
fn package_name(package_id: &str) -> String {
    let (path, fragment) = package_id.rsplit_once('#').unwrap_or((package_id, ""));
    match fragment.split_once('@') {
        Some((name, _version)) => name.to_owned(),
        None => path.rsplit('/').next().unwrap_or(path).to_owned(),
    }
}

/// The `plant` binary.
pub fn plant_bin() -> PathBuf {
    binary("plant", "plant")
}

type Registry = Arc<Mutex<Vec<Arc<Mutex<Child>>>>>;

/// A unique domain and scratch directory for one test.
///
/// Dropping it kills every process spawned with [`TestDomain::spawn`] that is still running,
/// then removes the domain's shared memory and iceoryx2 files, and the scratch directory
/// (kept when the test failed, for its logs).
pub struct TestDomain {
    domain: Domain,
    dir: PathBuf,
    children: Registry,
}

impl TestDomain {
    pub fn new(stem: &str) -> Self {
        let domain = Domain::unique(stem);
        let dir = std::env::temp_dir()
            .join("delayguard-tests")
            .join(domain.as_str());
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("creating {}: {e}", dir.display()));
        Self {
            domain,
            dir,
            children: Arc::default(),
        }
    }

    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    pub fn name(&self) -> &str {
        self.domain.as_str()
    }

    /// The scratch directory (scenario files, process logs, records).
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes `contents` to `name` in the scratch directory; returns the path.
    pub fn write_file(&self, name: &str, contents: &str) -> PathBuf {
        let path = self.dir.join(name);
        std::fs::write(&path, contents)
            .unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
        path
    }

    /// A node of this test process in the domain.
    pub fn node(&self, name: &str) -> DomainNode {
        DomainNode::new(&self.domain, name).unwrap_or_else(|e| panic!("test node: {e}"))
    }

    /// Starts `program` with `args`; stdout and stderr go to `<label>.stdout` / `.stderr` in
    /// the scratch directory.
    pub fn spawn(&self, label: &str, program: &Path, args: &[&str]) -> Proc {
        let stdout_path = self.dir.join(format!("{label}.stdout"));
        let stderr_path = self.dir.join(format!("{label}.stderr"));
        let file = |p: &Path| {
            std::fs::File::create(p).unwrap_or_else(|e| panic!("creating {}: {e}", p.display()))
        };
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file(&stdout_path))
            .stderr(file(&stderr_path))
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", program.display()));
        let child = Arc::new(Mutex::new(child));
        self.children
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(child.clone());
        Proc {
            label: label.to_owned(),
            child,
            stdout_path,
            stderr_path,
        }
    }

    /// Starts the plant on `scenario` in this domain, with extra `args`.
    pub fn spawn_plant(&self, scenario: &Path, args: &[&str]) -> Proc {
        let scenario = scenario.to_string_lossy().into_owned();
        let mut all = vec!["--scenario", &scenario, "--domain", self.name()];
        all.extend_from_slice(args);
        self.spawn("plant", &plant_bin(), &all)
    }

    /// Files of this domain in `/dev/shm`.
    pub fn shm_files(&self) -> Vec<String> {
        let prefix = self.domain.shm_prefix();
        std::fs::read_dir("/dev/shm")
            .map(|d| {
                d.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.starts_with(&prefix))
                    .collect()
            })
            .unwrap_or_default()
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        for child in self
            .children
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .drain(..)
        {
            kill_and_reap(&child);
        }
        let _ = self.domain.remove_resources();
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        } else {
            eprintln!("test files kept in {}", self.dir.display());
        }
    }
}

fn kill_and_reap(child: &Mutex<Child>) {
    let mut c = child.lock().unwrap_or_else(|p| p.into_inner());
    // An unreaped child keeps its pid, so this can only hit our own process.
    if let Ok(None) = c.try_wait() {
        let _ = c.kill();
    }
    let _ = c.wait();
}

/// A signal [`Proc::signal`] can send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    Int,
    Term,
}

/// A child process of a test. Dropping it kills it (SIGKILL) if it still runs.
pub struct Proc {
    label: String,
    child: Arc<Mutex<Child>>,
    stdout_path: PathBuf,
    stderr_path: PathBuf,
}

impl Proc {
    pub fn pid(&self) -> u32 {
        self.child.lock().unwrap_or_else(|p| p.into_inner()).id()
    }

    /// Exit status if it has exited, without waiting.
    pub fn try_status(&self) -> Option<ExitStatus> {
        self.child
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .try_wait()
            .ok()
            .flatten()
    }

    /// Sends `sig` (through the shell's `kill`, which every POSIX system has).
    pub fn signal(&self, sig: Signal) {
        if self.try_status().is_some() {
            return;
        }
        let name = match sig {
            Signal::Int => "INT",
            Signal::Term => "TERM",
        };
        let status = Command::new("sh")
            .args(["-c", &format!("kill -s {name} {}", self.pid())])
            .status()
            .expect("running sh to send a signal");
        assert!(status.success(), "kill -s {name} {} failed", self.pid());
    }

    /// Waits up to `timeout` for the process to exit.
    pub fn wait_exit(&self, timeout: Duration) -> Option<ExitStatus> {
        wait_for(timeout, Duration::from_millis(10), || self.try_status())
    }

    /// Everything the process wrote to stdout so far.
    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout_path).unwrap_or_default()
    }

    /// Everything the process wrote to stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    /// The last `n` lines of stderr, for failure messages.
    pub fn stderr_tail(&self, n: usize) -> String {
        let Ok(f) = std::fs::File::open(&self.stderr_path) else {
            return String::new();
        };
        let lines: Vec<String> = BufReader::new(f).lines().map_while(Result::ok).collect();
        let from = lines.len().saturating_sub(n);
        format!(
            "--- {} stderr (last {n} lines) ---\n{}",
            self.label,
            lines[from..].join("\n")
        )
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        kill_and_reap(&self.child);
    }
}

/// Polls `f` every `poll` until it returns `Some` or `timeout` has passed.
pub fn wait_for<T>(
    timeout: Duration,
    poll: Duration,
    mut f: impl FnMut() -> Option<T>,
) -> Option<T> {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if start.elapsed() >= timeout {
            return None;
        }
        std::thread::sleep(poll);
    }
}

#[cfg(test)]
mod tests {
    use super::package_name;

    #[test]
    fn package_names_are_read_from_both_package_id_forms() {
        assert_eq!(package_name("path+file:///work/x/guard#0.1.0"), "guard");
        assert_eq!(
            package_name("path+file:///work/x/tests#delayguard-tests@0.1.0"),
            "delayguard-tests"
        );
        assert_eq!(
            package_name("registry+https://example.org/index#serde@1.0.230"),
            "serde"
        );
    }
}
