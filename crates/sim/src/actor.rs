//! The actor: a walking person who follows a route polyline with smooth turns, or roams the
//! walkable grid from one random reachable goal to the next along A* shortest paths. It also
//! offers the drone's only knowledge of the future: a constant-velocity forecast from the
//! positions observed over the last second.

use std::collections::VecDeque;
use std::sync::Arc;

use cinedrone_world::{DVec2, HeightMap, Route};
use pathfinding::prelude::astar;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::ActorConfig;

/// Labels of the 8-connected components of walkable cells (`u32::MAX` for unwalkable), so
/// that a roaming goal is always reachable.
#[derive(Clone, Debug)]
pub struct Walkable {
    labels: Vec<u32>,
    cols: usize,
    /// Walkable cells per label.
    sizes: Vec<usize>,
}

impl Walkable {
    /// Labels the walkable cells of `map`.
    pub fn new(map: &HeightMap, max_height: f64) -> Walkable {
        let (rows, cols) = (map.rows(), map.cols());
        let mut labels = vec![u32::MAX; rows * cols];
        let mut sizes = vec![];
        let mut stack = vec![];
        for start in 0..rows * cols {
            if labels[start] != u32::MAX || !map.walkable(start / cols, start % cols, max_height) {
                continue;
            }
            let label = sizes.len() as u32;
            let mut size = 0;
            labels[start] = label;
            stack.push(start);
            while let Some(i) = stack.pop() {
                size += 1;
                for (r, c) in neighbours(map, i / cols, i % cols, max_height) {
                    let j = r * cols + c;
                    if labels[j] == u32::MAX {
                        labels[j] = label;
                        stack.push(j);
                    }
                }
            }
            sizes.push(size);
        }
        Walkable { labels, cols, sizes }
    }

    /// Component label of cell (r, c), `None` if not walkable.
    pub fn label(&self, r: usize, c: usize) -> Option<u32> {
        let l = self.labels[r * self.cols + c];
        (l != u32::MAX).then_some(l)
    }

    /// The label of the largest component.
    pub fn largest(&self) -> Option<u32> {
        (0..self.sizes.len()).max_by_key(|i| (self.sizes[*i], std::cmp::Reverse(*i))).map(|i| i as u32)
    }
}

/// Walkable 8-neighbours of a cell; a diagonal step needs both cells beside it walkable so
/// the path never cuts an obstacle's corner.
fn neighbours(map: &HeightMap, r: usize, c: usize, max_h: f64) -> impl Iterator<Item = (usize, usize)> + '_ {
    const D: [(i64, i64); 8] = [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)];
    let (rows, cols) = (map.rows() as i64, map.cols() as i64);
    D.iter().filter_map(move |&(dr, dc)| {
        let (nr, nc) = (r as i64 + dr, c as i64 + dc);
        if nr < 0 || nc < 0 || nr >= rows || nc >= cols {
            return None;
        }
        let (nr, nc) = (nr as usize, nc as usize);
        if !map.walkable(nr, nc, max_h) {
            return None;
        }
        if dr != 0 && dc != 0 && !(map.walkable(nr, c, max_h) && map.walkable(r, nc, max_h)) {
            return None;
        }
        Some((nr, nc))
    })
}

/// Shortest 8-connected path of cell centres from `a` to `b` over walkable cells (A*).
pub fn shortest_path(map: &HeightMap, a: (usize, usize), b: (usize, usize), max_h: f64) -> Option<Vec<DVec2>> {
    // Integer costs in millimetres so A* works on exact integers.
    let straight = (map.cell() * 1000.0).round() as u64;
    let diagonal = (map.cell() * 1000.0 * std::f64::consts::SQRT_2).round() as u64;
    let heuristic = |&(r, c): &(usize, usize)| {
        let dr = r.abs_diff(b.0) as u64;
        let dc = c.abs_diff(b.1) as u64;
        let (lo, hi) = (dr.min(dc), dr.max(dc));
        lo * diagonal + (hi - lo) * straight
    };
    let (cells, _) = astar(&a, |&(r, c)| neighbours(map, r, c, max_h).map(move |(nr, nc)| ((nr, nc), if nr != r && nc != c { diagonal } else { straight })), heuristic, |p| *p == b)?;
    Some(cells.into_iter().map(|(r, c)| map.cell_center(r, c)).collect())
}

/// How the actor chooses where to walk.
// The roaming variant carries its generator inline: an actor is cloned at every branch of
// the oracle's search, and a boxed generator would cost an allocation per clone.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
enum Mode {
    /// Follows a named route, turning back at either end.
    Route { route: Arc<Route>, length: f64, s: f64, dir: f64 },
    /// Walks A* paths to random reachable goals. `s` is the carrot's arc length, `along`
    /// the actor's own progress (its projection on the path) and `stuck` the ticks in a row
    /// it could not move.
    Roam { path: Arc<Route>, length: f64, s: f64, along: f64, stuck: u32, rng: ChaCha8Rng, label: u32 },
}

/// The actor's state. Cheap to clone (routes and paths are shared).
#[derive(Clone, Debug)]
pub struct Actor {
    /// Feet position (x, y).
    pub pos: DVec2,
    /// Velocity (m/s).
    pub vel: DVec2,
    /// Smoothed heading, radians counter-clockwise from east.
    pub heading: f64,
    mode: Mode,
    /// (time, position) of the last `forecast_window_s` seconds, oldest first.
    history: VecDeque<(f64, DVec2)>,
}

impl Actor {
    /// An actor on `route` starting at arc length `s0`, heading along it.
    pub fn on_route(route: Arc<Route>, s0: f64, cfg: &ActorConfig) -> Actor {
        let length = route.length();
        let pos = route.point_at(s0);
        let ahead = route.point_at(s0 + cfg.lookahead_m) - pos;
        let heading = ahead.y.atan2(ahead.x);
        Actor { pos, vel: DVec2::ZERO, heading, mode: Mode::Route { route, length, s: s0 + cfg.lookahead_m, dir: 1.0 }, history: VecDeque::new() }
    }

    /// A roaming actor standing at `pos`, choosing goals with `rng` within component `label`.
    pub fn roaming(map: &HeightMap, walk: &Walkable, pos: DVec2, label: u32, mut rng: ChaCha8Rng, cfg: &ActorConfig) -> Actor {
        let path = next_roam_path(map, walk, pos, label, &mut rng, cfg);
        let length = path.length();
        let ahead = path.point_at(cfg.lookahead_m) - pos;
        let heading = if ahead.length() > 1e-9 { ahead.y.atan2(ahead.x) } else { 0.0 };
        Actor { pos, vel: DVec2::ZERO, heading, mode: Mode::Roam { path: Arc::new(path), length, s: cfg.lookahead_m, along: 0.0, stuck: 0, rng, label }, history: VecDeque::new() }
    }

    /// Walks one tick of `dt` seconds at time `t` (the time after the tick).
    pub fn step(&mut self, map: &HeightMap, walk: &Walkable, cfg: &ActorConfig, t: f64, dt: f64) {
        let ds = cfg.speed * dt;
        let walkable = |p: DVec2| map.walkable_at(p, cfg.walkable_max_height);
        // Move the carrot along the path; the actor walks toward it, so corners are rounded.
        let new_pos = match &mut self.mode {
            Mode::Route { route, length, s, dir } => {
                *s += *dir * ds;
                if *s > *length {
                    *s = 2.0 * *length - *s;
                    *dir = -1.0;
                } else if *s < 0.0 {
                    *s = -*s;
                    *dir = 1.0;
                }
                let new_pos = step_toward(self.pos, route.point_at(*s), ds);
                // Never step onto an unwalkable cell (a lookahead corner could cut one).
                if walkable(new_pos) { new_pos } else { self.pos }
            }
            Mode::Roam { path, length, s, along, stuck, rng, label } => {
                // A roaming actor must never stay blocked: the carrot only runs `lookahead_m`
                // ahead of the actor's own progress (it used to run on to the path's end while
                // a refused step held the actor, which then stood there for good, 48 % of the
                // time on a fresh neighborhood), a refused shortcut falls back to the path
                // itself and then to sliding along one axis, and an actor that still cannot
                // move for `ROAM_STUCK_S` walks a fresh path from where it stands.
                *along = project(path, self.pos, *along, *s + ds);
                *s = (*s + ds).min(*along + cfg.lookahead_m);
                let at_end = *along >= *length - 1e-6 || (*s >= *length && (path.points.last().copied().unwrap_or(self.pos) - self.pos).length() < 0.5 * cfg.lookahead_m);
                let stuck_too_long = *stuck as f64 * dt >= ROAM_STUCK_S;
                if at_end || stuck_too_long {
                    let next = next_roam_path(map, walk, self.pos, *label, rng, cfg);
                    *length = next.length();
                    *path = Arc::new(next);
                    *along = 0.0;
                    *s = cfg.lookahead_m.min(*length);
                    *stuck = 0;
                }
                let candidates = [step_toward(self.pos, path.point_at(*s), ds), step_toward(self.pos, path.point_at((*along + ds).min(*length)), ds), step_toward(self.pos, path.point_at((*along + 0.5 * map.cell()).min(*length)), ds)];
                let slide = |p: DVec2| [DVec2::new(p.x, self.pos.y), DVec2::new(self.pos.x, p.y)];
                let new_pos = candidates.into_iter().chain(slide(candidates[0])).find(|p| walkable(*p) && (*p - self.pos).length() > 1e-9).unwrap_or(self.pos);
                // A path that is a single point (an island with no goal) is the only reason to
                // stand still, and then it is not "stuck".
                let moving = (new_pos - self.pos).length() > 1e-9;
                *stuck = if moving || *length < 1e-9 { 0 } else { *stuck + 1 };
                new_pos
            }
        };
        self.moved_to(new_pos, cfg, t, dt);
    }

    /// A guess at how the actor walks on, from what an observer of it knows: where it
    /// stands, how it has moved over the last forecast window, and the walkable map; not its
    /// route or its goal. An actor that walks goes on the way its last tick went, or, in a
    /// turn, the way the turn leads ([`going_on`]). It is guessed to roam as
    /// [`Actor::roaming`] does (shortest paths to random reachable places), from where it
    /// stands, on the first drawn path that heads that way (within
    /// [`GUESS_GOAL_CONE_DEG`], in [`GUESS_GOAL_TRIES`] draws). When none does, it walks
    /// straight on at its pace while the ground ahead is walkable, up to
    /// [`GUESS_STRAIGHT_M`] (about the next two decisions), and then roams, its first path
    /// leaving the same way (within 60°; any way when no such path is found in 64 draws).
    /// One that stands still roams from where it stands. Drawn with `rng`, so several
    /// guesses sample where the actor may go.
    pub fn guess(&self, map: &HeightMap, walk: &Walkable, cfg: &ActorConfig, rng: ChaCha8Rng) -> Actor {
        self.guess_as(GuessKind::Goal, map, walk, cfg, rng)
    }

    /// [`Actor::guess`] of the given kind: [`GuessKind::Straight`] skips the path to a goal
    /// and walks straight on first.
    pub fn guess_as(&self, kind: GuessKind, map: &HeightMap, walk: &Walkable, cfg: &ActorConfig, mut rng: ChaCha8Rng) -> Actor {
        let label = map.cell_of(self.pos).and_then(|(r, c)| walk.label(r, c)).or_else(|| walk.largest()).unwrap_or(0);
        let v = self.forecast_velocity();
        // A walker carries on the way it goes: on `neighborhood@903` that guess is 0.9–1.8 m
        // off the actor's true position 6 s later, where a walker that left at once on a
        // shortest path (the first guess, turning at the grid's diagonals) was 3.4–6.1 m off
        // (docs/results.md, "Fourth round").
        // A walker in a turn finishes it: the guess goes on the way the turn leads, not the
        // way of the last second's mean, which lags behind it (on six roaming neighborhoods
        // that took the guess's error 6 s on from 1.77 to 1.64 m, and in turns from 4.1 to
        // 3.3 m: "Fifth round").
        let dir = if v.length() >= 0.3 { going_on(v, self.vel) } else { DVec2::ZERO };
        // A roaming walker walks a shortest path to a goal it drew, so where it goes on is
        // best guessed by such a path from where it stands that leaves the way it is going:
        // a goal drawn as the actor draws its goals, kept when its path heads within
        // `GUESS_GOAL_CONE_DEG` of that way. Such a path turns where the grid's paths turn,
        // round the next corner, where the straight walks into it (on six roaming
        // neighborhoods that took the guess's error 6 s / 12 s on from 1.64 / 5.17 m to
        // 1.35 / 4.23 m, and in turns from 3.27 / 8.04 to 2.32 / 6.10 m: "Sixth round").
        if dir != DVec2::ZERO && kind == GuessKind::Goal {
            let (pos, cos) = (self.pos, GUESS_GOAL_CONE_DEG.to_radians().cos());
            let heads_on = |route: &Route| {
                let ahead = route.point_at(cfg.lookahead_m) - pos;
                ahead.length() > 1e-9 && ahead.normalize().dot(dir) > cos
            };
            if let Some(route) = roam_path_where(map, walk, pos, label, &mut rng, cfg, GUESS_GOAL_TRIES, heads_on) {
                return self.roaming_on(route, rng, label, cfg);
            }
        }
        // No such path in `GUESS_GOAL_TRIES` draws (a walker heading for a wall, or off its
        // last path's way): straight on, then roaming.
        let end = if dir == DVec2::ZERO { self.pos } else { straight_on(map, self.pos, dir, GUESS_STRAIGHT_M, cfg) };
        let along = |route: &Route| {
            if dir == DVec2::ZERO {
                return true;
            }
            let ahead = route.point_at(cfg.lookahead_m) - end;
            ahead.length() > 1e-9 && ahead.normalize().dot(dir) > 0.5
        };
        let rest = roam_path_where(map, walk, end, label, &mut rng, cfg, 64, along).unwrap_or_else(|| next_roam_path(map, walk, end, label, &mut rng, cfg));
        let mut points = vec![self.pos];
        if (end - self.pos).length() > 1e-6 {
            points.push(end);
        }
        // `rest` has two points at least (a goal's path, or the fallback's [end, end]).
        points.extend(rest.points.iter().skip(1).copied());
        self.roaming_on(Route { points }, rng, label, cfg)
    }

    /// This actor, as it stands and has moved, roaming on from the start of `path` (which
    /// starts where it stands), its next goals drawn with `rng` within component `label`.
    fn roaming_on(&self, path: Route, rng: ChaCha8Rng, label: u32, cfg: &ActorConfig) -> Actor {
        let length = path.length();
        let mode = Mode::Roam { path: Arc::new(path), length, s: cfg.lookahead_m.min(length), along: 0.0, stuck: 0, rng, label };
        Actor { pos: self.pos, vel: self.vel, heading: self.heading, mode, history: self.history.clone() }
    }

    /// An actor known only from outside observations (a real flight's tracker): it stands at
    /// `pos` with `heading` at time `t` and moves only by [`Actor::observed_at`].
    pub fn observed(pos: DVec2, heading: f64, t: f64) -> Actor {
        let route = Arc::new(Route { points: vec![pos, pos + DVec2::new(heading.cos(), heading.sin())] });
        let mut a = Actor { pos, vel: DVec2::ZERO, heading, mode: Mode::Route { route, length: 1.0, s: 0.0, dir: 0.0 }, history: VecDeque::new() };
        a.observe(t);
        a
    }

    /// Moves the actor to `pos`, observed at time `t`, `dt` seconds after the last
    /// observation: velocity, heading and forecast follow exactly as [`Actor::step`] updates
    /// them after its own move, so a flight's forecast is the simulator's.
    pub fn observed_at(&mut self, pos: DVec2, cfg: &ActorConfig, t: f64, dt: f64) {
        self.moved_to(pos, cfg, t, dt);
    }

    /// The bookkeeping after a move to `new_pos` at time `t`: velocity, smoothed heading and
    /// the forecast's history.
    fn moved_to(&mut self, new_pos: DVec2, cfg: &ActorConfig, t: f64, dt: f64) {
        self.vel = (new_pos - self.pos) / dt;
        self.pos = new_pos;
        if self.vel.length() > 1e-6 {
            let dir = self.vel.normalize();
            let h = DVec2::new(self.heading.cos(), self.heading.sin());
            let k = (dt / cfg.heading_tau_s).min(1.0);
            let blended = h + (dir - h) * k;
            if blended.length() > 1e-9 {
                self.heading = blended.y.atan2(blended.x);
            }
        }
        self.history.push_back((t, self.pos));
        while self.history.front().is_some_and(|(t0, _)| t - *t0 > cfg.forecast_window_s + 1e-9) {
            self.history.pop_front();
        }
    }

    /// Records the current position as observed at time `t` (the start of an episode).
    pub fn observe(&mut self, t: f64) {
        self.history.clear();
        self.history.push_back((t, self.pos));
    }

    /// Constant-velocity estimate from the observed positions of the last window.
    pub fn forecast_velocity(&self) -> DVec2 {
        match (self.history.front(), self.history.back()) {
            (Some((t0, p0)), Some((t1, p1))) if t1 - t0 > 1e-9 => (*p1 - *p0) / (t1 - t0),
            _ => DVec2::ZERO,
        }
    }

    /// Forecast feet position `tau` seconds ahead (constant velocity).
    pub fn forecast(&self, tau: f64) -> DVec2 {
        self.pos + self.forecast_velocity() * tau
    }

    /// Heading implied by the forecast (the smoothed heading when standing still).
    pub fn forecast_heading(&self) -> f64 {
        let v = self.forecast_velocity();
        if v.length() > 0.3 { v.y.atan2(v.x) } else { self.heading }
    }
}

/// How far (m) a guess of a walking actor walks straight on before it roams (default 17: 12 s
/// at 1.4 m/s, two decisions of 6 s; chosen on the validation suite).
pub const GUESS_STRAIGHT_M: f64 = 17.0;

/// How far (degrees) the last tick's direction must have turned from the forecast window's
/// mean for a guess to take the actor as turning (default 5; chosen on the validation
/// suites).
pub const GUESS_TURN_DEG: f64 = 5.0;

/// What a guess of a walking actor takes it to do first.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GuessKind {
    /// Walk a shortest path to a goal that lies the way it goes (what a roaming actor does).
    Goal,
    /// Walk straight on up to [`GUESS_STRAIGHT_M`] (what a route follower on a straight
    /// stretch does), then roam.
    Straight,
}

/// How far (degrees) the way a guessed path heads, `lookahead_m` along it, may be from the
/// way the walker goes on (default 25; chosen on the validation suites).
pub const GUESS_GOAL_CONE_DEG: f64 = 25.0;

/// How many goals a guess draws for a path that heads the walker's way before it falls back
/// to walking straight on (default 128).
pub const GUESS_GOAL_TRIES: usize = 128;

/// The unit direction a walker is guessed to go on in, from its mean velocity over the
/// forecast window `mean` (at least 0.3 m/s) and its velocity over the last tick `now`: the
/// last tick's direction; or, when that has turned from the mean's by [`GUESS_TURN_DEG`] or
/// more, the first of the eight compass directions at or past it in the sense of the turn.
/// Walkers on the walkable grid go in those eight directions between turns, so a turn is
/// guessed to go on to the next of them and no further.
fn going_on(mean: DVec2, now: DVec2) -> DVec2 {
    let mean_dir = mean.normalize();
    if now.length() < 0.3 {
        return mean_dir;
    }
    let (a0, a1) = (mean_dir.y.atan2(mean_dir.x), now.y.atan2(now.x));
    let mut turn = a1 - a0;
    while turn > std::f64::consts::PI {
        turn -= 2.0 * std::f64::consts::PI;
    }
    while turn < -std::f64::consts::PI {
        turn += 2.0 * std::f64::consts::PI;
    }
    if turn.abs() < GUESS_TURN_DEG.to_radians() {
        return now.normalize();
    }
    let q = std::f64::consts::FRAC_PI_4;
    let to = if turn > 0.0 { (a1 / q).ceil() * q } else { (a1 / q).floor() * q };
    DVec2::new(to.cos(), to.sin())
}

/// The farthest point up to `max` metres from `from` along the unit `dir` with walkable
/// ground all the way (tested every quarter cell).
fn straight_on(map: &HeightMap, from: DVec2, dir: DVec2, max: f64, cfg: &ActorConfig) -> DVec2 {
    let step = 0.25 * map.cell();
    let mut end = from;
    let mut t = step;
    while t <= max {
        let p = from + dir * t;
        if !map.walkable_at(p, cfg.walkable_max_height) {
            break;
        }
        end = p;
        t += step;
    }
    end
}

/// How long a roaming actor may be unable to move before it walks a fresh path, in s.
pub const ROAM_STUCK_S: f64 = 1.0;

/// A step of at most `ds` from `from` toward `to`.
fn step_toward(from: DVec2, to: DVec2, ds: f64) -> DVec2 {
    let d = to - from;
    let dist = d.length();
    if dist > 1e-9 { from + d * (ds.min(dist) / dist) } else { from }
}

/// Arc length in [`lo`, `hi`] of the point of `path` nearest to `p`, never less than `lo`
/// (the actor's progress only moves forward).
fn project(path: &Route, p: DVec2, lo: f64, hi: f64) -> f64 {
    let (mut best, mut best_d2) = (lo, f64::INFINITY);
    let mut s0 = 0.0;
    for w in path.points.windows(2) {
        if s0 > hi {
            break;
        }
        let l = (w[1] - w[0]).length();
        if s0 + l >= lo && l > 0.0 {
            // The nearest point of this segment's part inside [lo, hi].
            let u_lo = ((lo - s0) / l).max(0.0);
            let u_hi = ((hi - s0) / l).min(1.0).max(u_lo);
            let u = ((p - w[0]).dot(w[1] - w[0]) / (l * l)).clamp(u_lo, u_hi);
            let d2 = (w[0] + (w[1] - w[0]) * u - p).length_squared();
            if d2 < best_d2 {
                (best, best_d2) = (s0 + u * l, d2);
            }
        }
        s0 += l;
    }
    best.max(lo)
}

/// A path from `pos` to a random reachable goal within `roam_max_goal_m`.
fn next_roam_path(map: &HeightMap, walk: &Walkable, pos: DVec2, label: u32, rng: &mut ChaCha8Rng, cfg: &ActorConfig) -> Route {
    roam_path_where(map, walk, pos, label, rng, cfg, 200, |_| true).unwrap_or(Route { points: vec![pos, pos] })
}

/// The first of up to `tries` random goals (drawn as [`next_roam_path`] draws them) whose
/// shortest path `accept` takes; `None` when none was.
#[allow(clippy::too_many_arguments)]
fn roam_path_where(map: &HeightMap, walk: &Walkable, pos: DVec2, label: u32, rng: &mut ChaCha8Rng, cfg: &ActorConfig, tries: usize, accept: impl Fn(&Route) -> bool) -> Option<Route> {
    let start = map.cell_of(pos).unwrap_or((0, 0));
    for _ in 0..tries {
        let off = DVec2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * cfg.roam_max_goal_m;
        if off.length() < cfg.roam_max_goal_m * 0.25 {
            continue;
        }
        let Some(goal) = map.cell_of(pos + off) else { continue };
        if walk.label(goal.0, goal.1) != Some(label) {
            continue;
        }
        if let Some(mut pts) = shortest_path(map, start, goal, cfg.walkable_max_height) {
            pts[0] = pos;
            if pts.len() >= 2 {
                let route = Route { points: pts };
                if accept(&route) {
                    return Some(route);
                }
            }
        }
    }
    // A tiny island with no goal far enough (the caller stands still), or nothing accepted.
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use cinedrone_world::ObjectClass;
    use rand::SeedableRng;

    #[test]
    fn route_follower_turns_smoothly_and_keeps_speed() {
        let map = HeightMap::flat(100, 100, 1.0);
        let walk = Walkable::new(&map, 0.3);
        let route = Arc::new(Route { points: vec![DVec2::new(10.0, 10.0), DVec2::new(50.0, 10.0), DVec2::new(50.0, 60.0)] });
        let cfg = ActorConfig::default();
        let mut a = Actor::on_route(route, 0.0, &cfg);
        let mut last_heading = a.heading;
        for i in 1..=600 {
            a.step(&map, &walk, &cfg, i as f64 * 0.1, 0.1);
            let turn = (a.heading - last_heading).abs();
            assert!(turn < 0.35, "tick {i}: heading jumped by {turn}");
            last_heading = a.heading;
            assert!(a.vel.length() <= cfg.speed + 1e-9);
        }
        // After 60 s at 1.4 m/s the actor has gone round the corner and north.
        assert!(a.pos.y > 40.0 && (a.pos.x - 50.0).abs() < 1.0, "{:?}", a.pos);
        assert!((a.forecast_velocity() - DVec2::new(0.0, 1.4)).length() < 0.05);
    }

    #[test]
    fn a_star_goes_around_a_wall() {
        let mut map = HeightMap::flat(40, 40, 1.0);
        map.fill_rect(19.0, 5.0, 21.0, 40.0, 5.0, ObjectClass::Building);
        let a = map.cell_of(DVec2::new(10.5, 30.5)).unwrap();
        let b = map.cell_of(DVec2::new(30.5, 30.5)).unwrap();
        let path = shortest_path(&map, a, b, 0.3).unwrap();
        assert!(path.iter().all(|p| map.walkable_at(*p, 0.3)));
        assert!(path.iter().any(|p| p.y < 5.0), "must pass south of the wall");
    }

    /// A guess is made of what an observer sees: two actors at the same place with the same
    /// observed past guess the same future for a seed, whatever route or goals they really
    /// have; the guess walks on walkable ground and leaves the way the actor was walking.
    #[test]
    fn a_guess_depends_only_on_what_was_observed() {
        let mut map = HeightMap::flat(80, 80, 1.0);
        map.fill_rect(30.0, 30.0, 50.0, 50.0, 8.0, ObjectClass::Building);
        let walk = Walkable::new(&map, 0.3);
        let cfg = ActorConfig::default();
        let route = Arc::new(Route { points: vec![DVec2::new(5.0, 10.0), DVec2::new(70.0, 10.0), DVec2::new(70.0, 70.0)] });
        let mut a = Actor::on_route(route, 0.0, &cfg);
        for i in 1..=50 {
            a.step(&map, &walk, &cfg, i as f64 * 0.1, 0.1);
        }
        // The same observed actor with a different hidden future: roaming to its own goals.
        let mut b = a.clone();
        let label = walk.label(7, 7).unwrap();
        b.mode = Actor::roaming(&map, &walk, a.pos, label, ChaCha8Rng::seed_from_u64(99), &cfg).mode;
        let v = a.forecast_velocity();
        assert!(v.length() > 1.0, "the actor walks east: {v:?}");
        let mut leaves_along = 0;
        for seed in 0..8 {
            let (mut ga, mut gb) = (a.guess(&map, &walk, &cfg, ChaCha8Rng::seed_from_u64(seed)), b.guess(&map, &walk, &cfg, ChaCha8Rng::seed_from_u64(seed)));
            let start = ga.pos;
            for i in 51..=250 {
                let t = i as f64 * 0.1;
                ga.step(&map, &walk, &cfg, t, 0.1);
                gb.step(&map, &walk, &cfg, t, 0.1);
                assert_eq!(ga.pos, gb.pos, "seed {seed}, tick {i}: the guess saw the hidden route");
                assert!(map.walkable_at(ga.pos, 0.3));
                if i == 60 {
                    leaves_along += ((ga.pos - start).dot(v) > 0.0) as usize;
                }
            }
        }
        assert_eq!(leaves_along, 8, "every guess first walks on the way the actor went");
        // Different seeds guess different futures.
        let end = |seed| {
            let mut g = a.guess(&map, &walk, &cfg, ChaCha8Rng::seed_from_u64(seed));
            (51..=400).for_each(|i| g.step(&map, &walk, &cfg, i as f64 * 0.1, 0.1));
            g.pos
        };
        assert!((1..8).any(|s| (end(s) - end(0)).length() > 5.0));
    }

    #[test]
    fn a_walking_actor_is_guessed_to_go_its_way_and_round_what_blocks_it() {
        let mut map = HeightMap::flat(80, 80, 1.0);
        map.fill_rect(40.0, 20.0, 50.0, 60.0, 8.0, ObjectClass::Building);
        let walk = Walkable::new(&map, 0.3);
        let cfg = ActorConfig::default();
        let route = Arc::new(Route { points: vec![DVec2::new(5.0, 10.0), DVec2::new(75.0, 10.0)] });
        let mut a = Actor::on_route(route.clone(), 0.0, &cfg);
        let mut toward_wall = Actor::on_route(Arc::new(Route { points: vec![DVec2::new(5.0, 40.0), DVec2::new(75.0, 40.0)] }), 0.0, &cfg);
        for i in 1..=100 {
            a.step(&map, &walk, &cfg, i as f64 * 0.1, 0.1);
            toward_wall.step(&map, &walk, &cfg, i as f64 * 0.1, 0.1);
        }
        for (seed, kind) in (0..8).flat_map(|seed| [(seed, GuessKind::Goal), (seed, GuessKind::Straight)]) {
            let (mut truth, mut g) = (a.clone(), a.guess_as(kind, &map, &walk, &cfg, ChaCha8Rng::seed_from_u64(seed)));
            let mut w = toward_wall.guess_as(kind, &map, &walk, &cfg, ChaCha8Rng::seed_from_u64(seed));
            let mut at_wall = None;
            for i in 101..=400 {
                let t = i as f64 * 0.1;
                truth.step(&map, &walk, &cfg, t, 0.1);
                g.step(&map, &walk, &cfg, t, 0.1);
                w.step(&map, &walk, &cfg, t, 0.1);
                // On the open street the straight guess walks where the actor walks for the
                // next 10 s. The goal guess heads the way it walks, on a path to a goal that
                // way, which need not stay on its line: 1.5 s on it has gone within the cone
                // of its path (plus the half cell between the actor's line and the grid's
                // cell centres), at its pace.
                if kind == GuessKind::Straight && i <= 200 {
                    assert!((g.pos - truth.pos).length() < 0.3, "seed {seed}, tick {i}: {:?} against {:?}", g.pos, truth.pos);
                }
                if kind == GuessKind::Goal && i == 115 {
                    let d = g.pos - a.pos;
                    assert!(d.length() > 1.9 && d.y.atan2(d.x).abs() < 35f64.to_radians(), "seed {seed}: {d:?} 1.5 s on");
                }
                assert!(map.walkable_at(w.pos, 0.3), "seed {seed}, {kind:?}, tick {i}: the guess walked into the wall");
                if i == 250 {
                    at_wall = Some(w.pos);
                }
            }
            // Toward the wall it stops short of it and goes on elsewhere, never stuck there.
            let (stop, end) = (at_wall.unwrap(), w.pos);
            assert!(stop.x < 40.0 && (end - stop).length() > 5.0, "seed {seed}, {kind:?}: stopped at {stop:?}, ended at {end:?}");
        }
    }

    /// A walker is guessed to go the way its last tick went, and one in a turn to go on to the
    /// next compass direction the turn leads to, no further.
    #[test]
    fn a_turning_walker_is_guessed_to_finish_its_turn() {
        let deg = |a: f64| DVec2::new(a.to_radians().cos(), a.to_radians().sin()) * 1.4;
        let close = |a: DVec2, b: DVec2| (a - b.normalize()).length() < 1e-12;
        assert!(close(going_on(deg(0.0), deg(0.0)), deg(0.0)));
        // Under GUESS_TURN_DEG: the last tick's way, not snapped.
        assert!(close(going_on(deg(0.0), deg(3.0)), deg(3.0)));
        assert!(close(going_on(deg(0.0), deg(10.0)), deg(45.0)));
        assert!(close(going_on(deg(0.0), deg(50.0)), deg(90.0)));
        assert!(close(going_on(deg(0.0), deg(-20.0)), deg(-45.0)));
        // Across the ±180° seam the turn's sense is still the short way round.
        assert!(close(going_on(deg(175.0), deg(-170.0)), deg(-135.0)));
        // A last tick too slow to say where it went: the mean's way.
        assert!(close(going_on(deg(30.0), deg(90.0) * 0.1), deg(30.0)));

        // An actor in a corner of its route, east then north, is guessed north, where it goes.
        let map = HeightMap::flat(80, 80, 1.0);
        let walk = Walkable::new(&map, 0.3);
        let cfg = ActorConfig::default();
        let route = Arc::new(Route { points: vec![DVec2::new(5.0, 10.0), DVec2::new(40.0, 10.0), DVec2::new(40.0, 75.0)] });
        let mut a = Actor::on_route(route, 0.0, &cfg);
        let mut i = 0;
        while !(a.vel.y > 0.0 && a.vel.normalize().dot(DVec2::Y) > 45f64.to_radians().cos()) {
            i += 1;
            a.step(&map, &walk, &cfg, i as f64 * 0.1, 0.1);
            assert!(i < 400, "the actor never turned north");
        }
        let mean = a.forecast_velocity().normalize();
        assert!(mean.dot(DVec2::Y) < 45f64.to_radians().cos(), "the window's mean still lags behind the turn: {mean:?}");
        let (mut truth, mut g) = (a.clone(), a.guess(&map, &walk, &cfg, ChaCha8Rng::seed_from_u64(1)));
        let lagging = a.pos + mean * (cfg.speed * 6.0);
        for k in 1..=60 {
            let t = (i + k) as f64 * 0.1;
            truth.step(&map, &walk, &cfg, t, 0.1);
            g.step(&map, &walk, &cfg, t, 0.1);
        }
        let (err, lag) = ((g.pos - truth.pos).length(), (lagging - truth.pos).length());
        assert!(err < 1.0 && lag > 4.0, "6 s on the guess is {err} m off, the window's mean {lag} m");
    }

    #[test]
    fn roaming_stays_on_walkable_ground() {
        let mut map = HeightMap::flat(60, 60, 1.0);
        map.fill_rect(20.0, 20.0, 40.0, 40.0, 8.0, ObjectClass::Building);
        let walk = Walkable::new(&map, 0.3);
        let cfg = ActorConfig { roam_max_goal_m: 40.0, ..Default::default() };
        let label = walk.largest().unwrap();
        let mut a = Actor::roaming(&map, &walk, DVec2::new(5.0, 5.0), label, ChaCha8Rng::seed_from_u64(3), &cfg);
        let start = a.pos;
        for i in 1..=1200 {
            a.step(&map, &walk, &cfg, i as f64 * 0.1, 0.1);
            assert!(map.walkable_at(a.pos, 0.3));
        }
        assert!((a.pos - start).length() > 1.0);
    }
}
