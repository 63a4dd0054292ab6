//! The rating run's clock: when a step opened, when its first rating came, when a rater was
//! last seen, and the pacing of the playback all read it. A run uses the real clock; a test
//! uses a manual one that moves only when told, so a 20 s window or a 30 s timeout takes no
//! real time and the test says exactly when it passes.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A clock: time since it started.
#[derive(Clone, Debug)]
pub struct Clock(Arc<Kind>);

#[derive(Debug)]
enum Kind {
    /// The wall clock, from this instant.
    Real(Instant),
    /// Test time, moved by [`Clock::advance`] and [`Clock::sleep`] only.
    Manual(Mutex<Duration>),
}

impl Default for Clock {
    fn default() -> Clock {
        Clock::real()
    }
}

impl Clock {
    /// The wall clock.
    pub fn real() -> Clock {
        Clock(Arc::new(Kind::Real(Instant::now())))
    }

    /// A clock at 0 that moves only by [`Clock::advance`] and [`Clock::sleep`].
    pub fn manual() -> Clock {
        Clock(Arc::new(Kind::Manual(Mutex::new(Duration::ZERO))))
    }

    /// Time since the clock started.
    pub fn now(&self) -> Duration {
        match &*self.0 {
            Kind::Real(t0) => t0.elapsed(),
            Kind::Manual(t) => *t.lock().unwrap_or_else(|p| p.into_inner()),
        }
    }

    /// Time since `then` (a reading of [`Clock::now`]).
    pub fn since(&self, then: Duration) -> Duration {
        self.now().saturating_sub(then)
    }

    /// Waits `d`: the real clock sleeps; a manual clock moves on by `d` at once, as tokio's
    /// paused time does when nothing else is due.
    pub fn sleep(&self, d: Duration) {
        match &*self.0 {
            Kind::Real(_) => std::thread::sleep(d),
            Kind::Manual(_) => self.advance(d),
        }
    }

    /// Moves a manual clock on by `d`; the real clock cannot be moved, and is left as it is.
    pub fn advance(&self, d: Duration) {
        if let Kind::Manual(t) = &*self.0 {
            *t.lock().unwrap_or_else(|p| p.into_inner()) += d;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manual_clock_moves_only_when_told() {
        let c = Clock::manual();
        assert_eq!(c.now(), Duration::ZERO);
        std::thread::sleep(Duration::from_millis(5));
        assert_eq!(c.now(), Duration::ZERO);
        c.sleep(Duration::from_secs(6));
        let then = c.now();
        c.clone().advance(Duration::from_millis(1500));
        assert_eq!((then, c.since(then)), (Duration::from_secs(6), Duration::from_millis(1500)));
        let real = Clock::real();
        real.advance(Duration::from_secs(100));
        assert!(real.now() < Duration::from_secs(100));
    }
}
