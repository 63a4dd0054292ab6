//! Test support shared by the web crate's integration tests.

pub mod cdp;
