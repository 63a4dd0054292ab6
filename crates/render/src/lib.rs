//! Pictures: shaded top-down maps of worlds with their routes, and of episodes with the
//! drone's path coloured by shot mode, collisions and occluded frames marked.

pub mod map;

pub use map::{MapOptions, RenderError, draw_map};
