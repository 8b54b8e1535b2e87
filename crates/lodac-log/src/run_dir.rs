//! Run directories (owned by the lead; see lib.rs).
