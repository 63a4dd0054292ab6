//! The web apps of cinedrone, served by axum over loopback with a token:
//!
//! - [`rate`]: a training run whose reward is live star ratings from people watching the
//!   drone camera (paper §III-C), with the frames streamed over a WebSocket and every rating
//!   committed to SQLite before it is acknowledged.
//! - `study`: the user study of the paper's §IV-C, clips ranked by participants.
//!
//! Only this crate and the binary speak HTTP; the simulator, planner, reward and agent below
//! it know nothing of the web.

pub mod auth;
pub mod csv_out;
pub mod errors;
pub mod http;
pub mod json_body;
pub mod rate;
pub mod serve;
pub mod study;
