//! Helpers shared by the integration tests that start processes.

use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

/// Wait for `child` up to `limit`; kill it (and fail) if it takes longer.
#[allow(dead_code)]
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

/// A RockSample team specification: RS(7,8), `robots` robots, seed 3, first trial 5.
#[allow(dead_code)]
pub fn rs_spec(
    arm: &str,
    robots: usize,
    episodes: u64,
) -> fedaif::runtime::TeamSpec<fedaif::testbed::rocksample::RockSample> {
    fedaif::runtime::TeamSpec::new(fedaif::runtime::TeamSettings {
        config: fedaif::testbed::rocksample::RsConfig::new(7, 8, robots),
        seed: 3,
        trial: 5,
        episodes,
        arm: arm.into(),
        encoding: fedaif::wire::Encoding::F64,
        startup_timeout: Duration::from_secs(10),
        phase_timeout: Duration::from_secs(10),
        tolerant: false,
        wait: Duration::from_millis(100),
    })
    .expect("a valid specification")
}
