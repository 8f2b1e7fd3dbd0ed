//! Logging: the library reports through `tracing`; [`init`] is the subscriber the
//! binaries install (stderr, level from `FEDAIF_LOG`: error, warn (the default), info,
//! debug or trace).

/// Install the binaries' subscriber: plain lines on stderr, at the level `FEDAIF_LOG`
/// names (warn when unset or unreadable). Calling it twice is harmless.
pub fn init() {
    let level = std::env::var("FEDAIF_LOG")
        .ok()
        .and_then(|v| v.parse::<tracing::Level>().ok())
        .unwrap_or(tracing::Level::WARN);
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_max_level(level)
        .with_target(false)
        .without_time()
        .try_init();
}
