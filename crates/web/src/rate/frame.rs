//! The camera-frame message of the rating page's WebSocket, written and read in this one
//! place: a binary message of `[u32 LE header length][JSON header][JPEG bytes]`, the header
//! a [`FrameHeader`]. The page's script reads the same layout (`page.html`, `onFrame`).

use serde::{Deserialize, Serialize};

/// What the page needs to know about a frame. (Fields in name order: the JSON keeps the
/// order the page has always received.)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameHeader {
    /// Episode, from 1.
    pub episode: u64,
    /// Index of the frame among those shown for the step, from 0.
    pub frame: usize,
    /// Frames shown for the step.
    pub frames: usize,
    /// Whether this is a replay of the step (the rater asked to see it again).
    pub replay: bool,
    /// The step's shot.
    pub shot: String,
    /// Step, from 1.
    pub step: u32,
    /// Simulated seconds since the step began.
    pub t: f64,
}

/// The message of a frame.
pub fn encode(header: &FrameHeader, jpeg: &[u8]) -> Vec<u8> {
    let head = serde_json::to_string(header).expect("a frame header serialises");
    let mut msg = Vec::with_capacity(4 + head.len() + jpeg.len());
    msg.extend_from_slice(&(head.len() as u32).to_le_bytes());
    msg.extend_from_slice(head.as_bytes());
    msg.extend_from_slice(jpeg);
    msg
}

/// The header and JPEG bytes of a message; `None` if it is not a frame message.
pub fn decode(msg: &[u8]) -> Option<(FrameHeader, &[u8])> {
    let n = u32::from_le_bytes(msg.get(..4)?.try_into().ok()?) as usize;
    let head = serde_json::from_slice(msg.get(4..4usize.checked_add(n)?)?).ok()?;
    Some((head, &msg[4 + n..]))
}

/// The replay copy of a streamed frame: the same JPEG with `replay` set in its header.
pub fn as_replay(msg: &[u8]) -> Option<Vec<u8>> {
    let (mut head, jpeg) = decode(msg)?;
    head.replay = true;
    Some(encode(&head, jpeg))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> FrameHeader {
        FrameHeader { episode: 3, frame: 4, frames: 60, replay: false, shot: "left".into(), step: 2, t: 0.5 }
    }

    #[test]
    fn a_frame_reads_back_as_written() {
        let msg = encode(&header(), &[0xFF, 0xD8, 1, 2, 3]);
        let n = u32::from_le_bytes(msg[..4].try_into().unwrap()) as usize;
        assert_eq!(&msg[4..4 + n], br#"{"episode":3,"frame":4,"frames":60,"replay":false,"shot":"left","step":2,"t":0.5}"#);
        assert_eq!(decode(&msg), Some((header(), &[0xFF, 0xD8, 1, 2, 3][..])));
    }

    #[test]
    fn replay_frames_keep_the_jpeg_and_flag_the_header() {
        let r = as_replay(&encode(&header(), &[0xFF, 0xD8, 9])).unwrap();
        let (h, jpeg) = decode(&r).unwrap();
        assert_eq!(h, FrameHeader { replay: true, ..header() });
        assert_eq!(jpeg, &[0xFF, 0xD8, 9]);
    }

    #[test]
    fn what_is_not_a_frame_decodes_to_none() {
        for bad in [&b""[..], &[1, 0], &[200, 0, 0, 0, b'{'], &[0xFF, 0xFF, 0xFF, 0xFF], &[2, 0, 0, 0, b'{', b'}']] {
            assert_eq!(decode(bad), None, "{bad:?}");
        }
    }
}
