//! Test support shared by the web apps' integration tests: a CDP driver for headless
//! Chromium and plain HTTP helpers.

pub mod cdp;
pub mod rate_run;
