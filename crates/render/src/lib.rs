//! Pictures: shaded top-down maps of worlds with their routes, and of episodes with the
//! drone's path coloured by shot mode, collisions and occluded frames marked; the camera
//! renderer (what the drone films, with the actor mask) and film clips of episodes.

pub mod camera;
pub mod chart;
pub mod film;
pub mod html;
pub mod map;

pub use camera::{Figure, Frame, RenderConfig, Scene, View};
pub use film::{ClipFormat, ClipOptions, ClipWriter, FilmError, Pose, Strip, Timeline, draw_strip, render_pose, write_png};
pub use map::{MapOptions, RenderError, draw_map};
