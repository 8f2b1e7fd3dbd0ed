//! Fusion rules and the increment ledger (placeholder while the families land).
