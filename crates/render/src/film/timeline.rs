//! An episode's frames as a timeline sampled at any instant ([`Timeline`], [`Pose`]), and the
//! gimbal camera's view at a pose ([`render_pose`]).

use super::*;

/// Where the camera and the actor are at one instant of an episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Time since the episode began (s).
    pub t: f64,
    /// Actor feet position (z = the ground under the actor).
    pub feet: DVec3,
    /// Actor heading (rad).
    pub heading: f64,
    /// Drone (camera) position.
    pub drone: DVec3,
    /// Index into the episode's steps of the step flown at this instant.
    pub step: usize,
}

/// The frames of an episode in time order, for sampling at any instant.
pub struct Timeline<'a> {
    pub(super) steps: &'a [StepInfo],
    pub(super) frames: Vec<(usize, &'a FrameRecord)>,
}

impl<'a> Timeline<'a> {
    /// The timeline of an episode's steps, as `run_episode` returns them.
    pub fn new(steps: &'a [StepInfo]) -> Result<Timeline<'a>, FilmError> {
        let frames: Vec<(usize, &FrameRecord)> = steps.iter().enumerate().flat_map(|(i, s)| s.frames.iter().map(move |f| (i, f))).collect();
        if frames.is_empty() {
            return Err(FilmError::EmptyEpisode);
        }
        Ok(Timeline { steps, frames })
    }

    /// The episode's steps.
    pub fn steps(&self) -> &'a [StepInfo] {
        self.steps
    }

    /// Time of the last recorded frame (s): the episode's length, shorter than planned if the
    /// drone collided.
    pub fn end(&self) -> f64 {
        self.frames.last().expect("a timeline has frames").1.t
    }

    /// The pose at time `t` (s since the episode began), interpolated linearly between the
    /// recorded frames around it (the heading the short way round). Before the first record
    /// (one tick in) it holds the first; `t` past the end is refused.
    pub fn pose(&self, t: f64) -> Result<Pose, FilmError> {
        let end = self.end();
        if !(t.is_finite() && t >= 0.0 && t <= end + 1e-9) {
            return Err(FilmError::TimeOutside { t, end });
        }
        // The first frame at or after t; its step is the one flown at t.
        let i = self.frames.partition_point(|(_, f)| f.t < t).min(self.frames.len() - 1);
        let (step, b) = self.frames[i];
        if i == 0 || b.t <= t {
            return Ok(Pose { t, feet: b.actor, heading: b.heading, drone: b.drone, step });
        }
        let a = self.frames[i - 1].1;
        let w = ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0);
        let dh = (b.heading - a.heading + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        Ok(Pose { t, feet: a.actor.lerp(b.actor, w), heading: a.heading + dh * w, drone: a.drone.lerp(b.drone, w), step })
    }

    /// The recorded frame nearest to time `t` (with the simulator's metrics of that tick).
    pub fn nearest(&self, t: f64) -> &'a FrameRecord {
        let i = self.frames.partition_point(|(_, f)| f.t < t).min(self.frames.len() - 1);
        let best = if i > 0 && (t - self.frames[i - 1].1.t).abs() <= (self.frames[i].1.t - t).abs() { i - 1 } else { i };
        self.frames[best].1
    }

    /// Times of the frames of a clip at `fps` frames per second lasting `duration` seconds (cut
    /// to the episode's length): `k / fps` for k = 0, 1, …
    pub fn frame_times(&self, fps: f64, duration: f64) -> Vec<f64> {
        let length = duration.min(self.end());
        let n = (length * fps + 1e-9).floor().max(0.0) as usize;
        (0..n).map(|k| k as f64 / fps).collect()
    }
}

/// Renders the gimbal camera's view at `pose` into `frame`: the drone looking at the actor's
/// centre, the actor drawn as the simulator's body.
pub fn render_pose(scene: &Scene, pose: &Pose, actor: &ActorConfig, camera: &CameraConfig, frame: &mut Frame) {
    let view = View::gimbal(pose.drone, pose.feet, actor, camera);
    scene.render_into(&view, Some(&Figure::actor(pose.feet, actor)), frame);
}
