//! Fixed-layout increment blocks. STUB: replaced by the implementation.
