//! The `fedaif` command line.
fn main() {}
