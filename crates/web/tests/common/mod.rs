//! Test support shared by the web apps' integration tests: a CDP driver for headless
//! Chromium, plain HTTP helpers, and starting a real rating run.

pub mod cdp;
pub mod rate_run;
