//! Helpers shared by the integration tests that start processes.

use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

/// Wait for `child` up to `limit`; kill it (and fail) if it takes longer.
pub fn wait_with_deadline(child: &mut Child, limit: Duration, what: &str) -> ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            return s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
