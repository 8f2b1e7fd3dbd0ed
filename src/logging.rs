//! Logging: the library reports through `tracing`; [`init`] is the subscriber the
//! binaries install (stderr, level from `FEDAIF_LOG`: error, warn (the default), info,
//! debug or trace). iceoryx2's own log goes through it too ([`init`]): its errors and
//! warnings are details of a failure that fedaif reports in one line of its own, so they
//! show from `FEDAIF_LOG=debug` on, and its state dumps only at `trace`.

use iceoryx2_log::{Log, LogLevel};

/// Forwards iceoryx2's log records to `tracing` (target `iceoryx2`).
struct Iceoryx2ToTracing;

impl Log for Iceoryx2ToTracing {
    fn log(&self, level: LogLevel, origin: std::fmt::Arguments, message: std::fmt::Arguments) {
        match level {
            // A fatal record precedes a panic inside iceoryx2: it is the one line to see.
            LogLevel::Fatal => tracing::error!(target: "iceoryx2", "iceoryx2: {message}"),
            LogLevel::Error | LogLevel::Warn => tracing::debug!(target: "iceoryx2", "iceoryx2: {message}"),
            // The origin is a dump of iceoryx2's state: kilobytes per line.
            LogLevel::Info | LogLevel::Debug | LogLevel::Trace => {
                tracing::trace!(target: "iceoryx2", "iceoryx2: {message} [{origin}]")
            }
        }
    }
}

static ICEORYX2_TO_TRACING: Iceoryx2ToTracing = Iceoryx2ToTracing;

/// The level `FEDAIF_LOG` names (warn when unset or unreadable).
pub fn level() -> tracing::Level {
    std::env::var("FEDAIF_LOG")
        .ok()
        .and_then(|v| v.parse::<tracing::Level>().ok())
        .unwrap_or(tracing::Level::WARN)
}

/// Install the binaries' subscriber: plain lines on stderr, at the level `FEDAIF_LOG`
/// names (warn when unset or unreadable), and route iceoryx2's log into it. Call it
/// before anything touches iceoryx2 (its logger can be set once). Calling it twice is
/// harmless.
pub fn init() {
    let level = level();
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_max_level(level)
        .with_target(false)
        .without_time()
        .try_init();
    route_iceoryx2(level);
}

/// Send iceoryx2's log records to `tracing`, formatting only those `level` would show
/// (iceoryx2 errors and warnings from debug on, everything at trace).
pub fn route_iceoryx2(level: tracing::Level) {
    let _ = iceoryx2_log::set_logger(&ICEORYX2_TO_TRACING);
    iceoryx2_log::set_log_level(if level >= tracing::Level::TRACE {
        LogLevel::Trace
    } else if level >= tracing::Level::DEBUG {
        LogLevel::Warn
    } else {
        LogLevel::Fatal
    });
}
