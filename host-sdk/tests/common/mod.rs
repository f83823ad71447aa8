//! Helpers shared by the host-sdk integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use serde_json::Value;
use std::io::Read;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Whether an external program the test needs is there. Missing, the test says so and passes,
/// unless ADIS_REQUIRE_EXTERNAL=1 (the suite sets it after installing everything): then it fails.
pub fn require_external(ok: bool, what: &str) -> bool {
    if !ok {
        assert!(
            std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "{what} missing (run scripts/setup.sh)"
        );
        eprintln!("SKIPPED: {what} missing (run scripts/setup.sh)");
    }
    ok
}

/// One JSON value per line.
pub fn json_lines(stdout: Vec<u8>) -> Vec<Value> {
    String::from_utf8(stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// An `adis sim` process; killed when dropped, so a failing test leaves nothing running.
pub struct Sim(Child);

impl Sim {
    /// `adis sim ARGS --status-every 0 --duration 60`, given 300 ms to bind its sockets.
    pub fn start(args: &[&str]) -> Sim {
        let child = Command::new(env!("CARGO_BIN_EXE_adis"))
            .arg("sim")
            .args(args)
            .args(["--status-every", "0", "--duration", "60"])
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(300));
        Sim(child)
    }

    /// Stops the simulator and returns what it logged.
    pub fn stop(mut self) -> String {
        // Let the simulator's loop take in what is still queued on its sockets.
        std::thread::sleep(Duration::from_millis(300));
        let _ = self.0.kill();
        let _ = self.0.wait();
        let mut log = String::new();
        if let Some(mut e) = self.0.stderr.take() {
            e.read_to_string(&mut log).unwrap();
        }
        log
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The repository's root.
pub fn repo_root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}
