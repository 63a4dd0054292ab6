//! Experience replay (Algorithm 1's "ER"): a ring buffer of transitions (s, a, R, s', done),
//! the oldest dropped first once it is full.

use std::io::{self, Read, Write};

use cinedrone_world::crop::CROP_CELLS;

use crate::net::State;

/// The top bit of a written replay's capacity: its states carry their motion.
const MOTION_FLAG: u64 = 1 << 63;

/// One decision step as the agent saw it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    /// State before the step.
    pub s: State,
    /// Action taken (shot index).
    pub a: u8,
    /// Reward R of the step.
    pub r: f32,
    /// State after the step.
    pub s2: State,
    /// Whether the episode ended with this step (collision or last step): y = R.
    pub done: bool,
}

impl Transition {
    /// The same step in the world mirrored about the actor's path (`State::mirrored`).
    pub fn mirrored(&self) -> Transition {
        Transition { s: self.s.mirrored(), a: crate::net::mirror_action(self.a), r: self.r, s2: self.s2.mirrored(), done: self.done }
    }
}

/// A ring buffer of transitions.
#[derive(Clone, Debug, PartialEq)]
pub struct Replay {
    capacity: usize,
    items: Vec<Transition>,
    /// Where the next push goes once full.
    next: usize,
}

impl Replay {
    /// An empty replay holding at most `capacity` transitions.
    pub fn new(capacity: usize) -> Replay {
        Replay { capacity: capacity.max(1), items: Vec::new(), next: 0 }
    }
    /// Transitions held.
    pub fn len(&self) -> usize {
        self.items.len()
    }
    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
    /// Capacity.
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Stores a transition, dropping the oldest when full.
    pub fn push(&mut self, t: Transition) {
        if self.items.len() < self.capacity {
            self.items.push(t);
        } else {
            self.items[self.next] = t;
            self.next = (self.next + 1) % self.capacity;
        }
    }
    /// Transition `i` (storage order).
    pub fn get(&self, i: usize) -> &Transition {
        &self.items[i]
    }

    /// Gives every held transition a new reward: `rewards[k]` is the reward of the k-th
    /// rewarded step since the replay was new, each stored as `per_reward` transitions in a
    /// row (2 with `mirror_replay`). Transitions already dropped are skipped. Returns how many
    /// were changed; 0 when `rewards` is shorter than what the replay holds (a mismatch the
    /// caller's bookkeeping would have to explain, so nothing is touched).
    pub fn relabel(&mut self, per_reward: usize, rewards: &[f32]) -> usize {
        let per = per_reward.max(1);
        let pushes = rewards.len() * per;
        if pushes < self.items.len() {
            return 0;
        }
        let full = self.items.len() == self.capacity;
        let mut changed = 0;
        for (j, t) in self.items.iter_mut().enumerate() {
            // Push index of slot j: in order while filling; once full, `next` is the oldest.
            let p = if full { pushes - self.capacity + (j + self.capacity - self.next) % self.capacity } else { j };
            let r = rewards[p / per];
            if t.r != r {
                t.r = r;
                changed += 1;
            }
        }
        changed
    }

    /// Writes the replay in a compact binary form; the states' motion too when `with_motion`
    /// (a run whose network reads it), marked by the capacity's top bit, so a replay without
    /// it keeps the bytes it had before motion existed.
    pub fn write_to(&self, w: &mut impl Write, with_motion: bool) -> io::Result<()> {
        w.write_all(&(self.capacity as u64 | if with_motion { MOTION_FLAG } else { 0 }).to_le_bytes())?;
        w.write_all(&(self.next as u64).to_le_bytes())?;
        w.write_all(&(self.items.len() as u64).to_le_bytes())?;
        for t in &self.items {
            for s in [&t.s, &t.s2] {
                w.write_all(&s.crop)?;
                w.write_all(&[s.shot])?;
                w.write_all(&s.count_norm.to_le_bytes())?;
                if with_motion {
                    for m in s.motion {
                        w.write_all(&m.to_le_bytes())?;
                    }
                }
            }
            w.write_all(&[t.a, t.done as u8])?;
            w.write_all(&t.r.to_le_bytes())?;
        }
        Ok(())
    }

    /// Reads what [`Replay::write_to`] wrote.
    pub fn read_from(r: &mut impl Read) -> io::Result<Replay> {
        let bad = |what: &str| io::Error::new(io::ErrorKind::InvalidData, format!("replay: {what}"));
        let mut u64b = [0u8; 8];
        let mut read_u64 = |r: &mut dyn Read| -> io::Result<u64> {
            r.read_exact(&mut u64b)?;
            Ok(u64::from_le_bytes(u64b))
        };
        let head = read_u64(r)?;
        let with_motion = head & MOTION_FLAG != 0;
        let capacity = (head & !MOTION_FLAG) as usize;
        let next = read_u64(r)? as usize;
        let len = read_u64(r)? as usize;
        if capacity == 0 || len > capacity || capacity > 100_000_000 || (len < capacity && next != 0) || next >= capacity.max(1) {
            return Err(bad("inconsistent header"));
        }
        // Reserve no more than a modest amount up front: a damaged header must fail on the
        // read, not on a huge allocation.
        let mut items = Vec::with_capacity(len.min(1 << 16));
        let mut f4 = [0u8; 4];
        for _ in 0..len {
            let mut states = [State::new([0; CROP_CELLS], 0, 0.0); 2];
            for s in &mut states {
                r.read_exact(&mut s.crop)?;
                let mut b = [0u8; 1];
                r.read_exact(&mut b)?;
                s.shot = b[0];
                r.read_exact(&mut f4)?;
                s.count_norm = f32::from_le_bytes(f4);
                if with_motion {
                    for m in &mut s.motion {
                        r.read_exact(&mut f4)?;
                        *m = f32::from_le_bytes(f4);
                    }
                }
            }
            let mut ad = [0u8; 2];
            r.read_exact(&mut ad)?;
            r.read_exact(&mut f4)?;
            if ad[0] > 3 || ad[1] > 1 || states.iter().any(|s| s.shot > 3) {
                return Err(bad("bad transition"));
            }
            items.push(Transition { s: states[0], a: ad[0], r: f32::from_le_bytes(f4), s2: states[1], done: ad[1] == 1 });
        }
        Ok(Replay { capacity, items, next })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(k: u8) -> Transition {
        let s = State { crop: [k; CROP_CELLS], shot: k % 4, count_norm: k as f32 / 10.0, motion: std::array::from_fn(|i| k as f32 - i as f32 * 0.25) };
        Transition { s, a: k % 4, r: k as f32 * 0.5, s2: s, done: k.is_multiple_of(2) }
    }

    #[test]
    fn ring_buffer_drops_oldest_and_round_trips() {
        let mut r = Replay::new(3);
        for k in 0..5 {
            r.push(t(k));
        }
        assert_eq!(r.len(), 3);
        let held: Vec<u8> = (0..3).map(|i| r.get(i).a).collect();
        assert_eq!(held, vec![3, 0, 2]);
        let mut buf = vec![];
        r.write_to(&mut buf, true).unwrap();
        let back = Replay::read_from(&mut buf.as_slice()).unwrap();
        assert_eq!(back, r);
        assert!(Replay::read_from(&mut &buf[..buf.len() - 1]).is_err());
        // Without motion the states come back with none, the rest the same.
        let mut plain = vec![];
        r.write_to(&mut plain, false).unwrap();
        assert_eq!(plain.len() + 3 * 2 * 4 * cinedrone_sim::MOTION_LEN, buf.len());
        let back = Replay::read_from(&mut plain.as_slice()).unwrap();
        for i in 0..3 {
            let (a, b) = (back.get(i), r.get(i));
            assert_eq!((a.s.crop, a.s.count_norm, a.s.motion, a.a, a.r), (b.s.crop, b.s.count_norm, [0.0; cinedrone_sim::MOTION_LEN], b.a, b.r));
        }
    }

    #[test]
    fn relabel_finds_each_transition_of_a_wrapped_ring() {
        // 5 rewarded steps, each stored twice (mirrored), in a ring of 7: pushes 3..9 remain.
        let mut r = Replay::new(7);
        for k in 0..5u8 {
            r.push(t(k));
            r.push(t(k));
        }
        let rewards = [10.0, 11.0, 12.0, 13.0, 14.0];
        assert_eq!(r.relabel(2, &rewards), 7);
        // Pushes 7, 8, 9 overwrote slots 0-2; slots 3-6 still hold pushes 3-6. Push p is
        // rewarded step p / 2.
        let got: Vec<f32> = (0..7).map(|j| r.get(j).r).collect();
        assert_eq!(got, vec![13.0, 14.0, 14.0, 11.0, 12.0, 12.0, 13.0]);
        assert_eq!(r.relabel(2, &rewards[..2]), 0, "too few rewards: nothing is touched");
        let mut f = Replay::new(10);
        for k in 0..3u8 {
            f.push(t(k));
        }
        assert_eq!(f.relabel(1, &[1.0, 2.0, 3.0]), 3);
        assert_eq!((f.get(0).r, f.get(2).r), (1.0, 3.0));
    }
}
