//! The autopilots' flight modes as MAVLink carries them: the HEARTBEAT's `custom_mode`, and
//! the parameters of `MAV_CMD_DO_SET_MODE`. PX4 packs a main mode in bits 16–23 and an AUTO
//! sub-mode in bits 24–31; ArduPilot Copter numbers its modes.

use mavlink::dialects::common::MavAutopilot;

/// The flight stack on the other end.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Autopilot {
    /// PX4: offboard control in OFFBOARD mode.
    Px4,
    /// ArduPilot Copter: offboard control in GUIDED mode.
    ArduPilot,
}

/// The modes `fly` and `sitl` use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Manual (PX4 MANUAL, ArduPilot STABILIZE): the pilot flies.
    Manual,
    /// Position hold by the pilot's sticks (PX4 POSCTL, ArduPilot POSHOLD).
    Position,
    /// Hover in place (PX4 AUTO.LOITER, ArduPilot LOITER).
    Hold,
    /// Climb to the takeoff altitude (PX4 AUTO.TAKEOFF; ArduPilot takes off in GUIDED).
    Takeoff,
    /// Land where it is (PX4 AUTO.LAND, ArduPilot LAND).
    Land,
    /// Return to launch and land (PX4 AUTO.RTL, ArduPilot RTL).
    Rtl,
    /// Follow a companion computer's setpoints (PX4 OFFBOARD, ArduPilot GUIDED).
    Offboard,
}

const PX4_MANUAL: u32 = 1;
const PX4_POSCTL: u32 = 3;
const PX4_AUTO: u32 = 4;
const PX4_OFFBOARD: u32 = 6;
const PX4_AUTO_TAKEOFF: u32 = 2;
const PX4_AUTO_LOITER: u32 = 3;
const PX4_AUTO_RTL: u32 = 5;
const PX4_AUTO_LAND: u32 = 6;

const APM_STABILIZE: u32 = 0;
const APM_GUIDED: u32 = 4;
const APM_LOITER: u32 = 5;
const APM_RTL: u32 = 6;
const APM_LAND: u32 = 9;
const APM_POSHOLD: u32 = 16;

impl Autopilot {
    /// Parses `px4` or `ardupilot`.
    pub fn parse(s: &str) -> Option<Autopilot> {
        match s {
            "px4" => Some(Autopilot::Px4),
            "ardupilot" => Some(Autopilot::ArduPilot),
            _ => None,
        }
    }

    /// Its HEARTBEAT `autopilot` value.
    pub fn mav_autopilot(self) -> MavAutopilot {
        match self {
            Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            Autopilot::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        }
    }

    /// The autopilot a HEARTBEAT announces, if one of ours.
    pub fn from_mav(a: MavAutopilot) -> Option<Autopilot> {
        match a {
            MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Autopilot::Px4),
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Autopilot::ArduPilot),
            _ => None,
        }
    }

    /// The HEARTBEAT `custom_mode` of `mode`.
    pub fn custom_mode(self, mode: Mode) -> u32 {
        let (main, sub) = self.set_mode_params(mode);
        match self {
            Autopilot::Px4 => (main << 16) | (sub << 24),
            Autopilot::ArduPilot => main,
        }
    }

    /// `MAV_CMD_DO_SET_MODE`'s custom mode (param 2) and sub-mode (param 3) for `mode`.
    pub fn set_mode_params(self, mode: Mode) -> (u32, u32) {
        match self {
            Autopilot::Px4 => match mode {
                Mode::Manual => (PX4_MANUAL, 0),
                Mode::Position => (PX4_POSCTL, 0),
                Mode::Hold => (PX4_AUTO, PX4_AUTO_LOITER),
                Mode::Takeoff => (PX4_AUTO, PX4_AUTO_TAKEOFF),
                Mode::Land => (PX4_AUTO, PX4_AUTO_LAND),
                Mode::Rtl => (PX4_AUTO, PX4_AUTO_RTL),
                Mode::Offboard => (PX4_OFFBOARD, 0),
            },
            Autopilot::ArduPilot => match mode {
                Mode::Manual => (APM_STABILIZE, 0),
                Mode::Position => (APM_POSHOLD, 0),
                Mode::Hold => (APM_LOITER, 0),
                Mode::Takeoff | Mode::Offboard => (APM_GUIDED, 0),
                Mode::Land => (APM_LAND, 0),
                Mode::Rtl => (APM_RTL, 0),
            },
        }
    }

    /// The mode of a HEARTBEAT `custom_mode`; `None` for modes we do not use.
    pub fn mode_of(self, custom: u32) -> Option<Mode> {
        match self {
            Autopilot::Px4 => self.mode_of_params((custom >> 16) & 0xff, (custom >> 24) & 0xff),
            Autopilot::ArduPilot => self.mode_of_params(custom, 0),
        }
    }

    /// The mode `MAV_CMD_DO_SET_MODE` asks for with custom mode `main` and sub-mode `sub`.
    pub fn mode_of_params(self, main: u32, sub: u32) -> Option<Mode> {
        match self {
            Autopilot::Px4 => match (main, sub) {
                (PX4_MANUAL, _) => Some(Mode::Manual),
                (PX4_POSCTL, _) => Some(Mode::Position),
                (PX4_OFFBOARD, _) => Some(Mode::Offboard),
                (PX4_AUTO, PX4_AUTO_LOITER) => Some(Mode::Hold),
                (PX4_AUTO, PX4_AUTO_TAKEOFF) => Some(Mode::Takeoff),
                (PX4_AUTO, PX4_AUTO_LAND) => Some(Mode::Land),
                (PX4_AUTO, PX4_AUTO_RTL) => Some(Mode::Rtl),
                _ => None,
            },
            Autopilot::ArduPilot => match main {
                APM_STABILIZE => Some(Mode::Manual),
                APM_POSHOLD => Some(Mode::Position),
                APM_GUIDED => Some(Mode::Offboard),
                APM_LOITER => Some(Mode::Hold),
                APM_LAND => Some(Mode::Land),
                APM_RTL => Some(Mode::Rtl),
                _ => None,
            },
        }
    }

    /// The name of the offboard mode on this autopilot.
    pub fn offboard_name(self) -> &'static str {
        match self {
            Autopilot::Px4 => "OFFBOARD",
            Autopilot::ArduPilot => "GUIDED",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_round_trip_and_px4_packs_main_and_sub_modes() {
        for ap in [Autopilot::Px4, Autopilot::ArduPilot] {
            for m in [Mode::Manual, Mode::Position, Mode::Hold, Mode::Land, Mode::Rtl, Mode::Offboard] {
                assert_eq!(ap.mode_of(ap.custom_mode(m)), Some(m), "{ap:?} {m:?}");
            }
        }
        // PX4's OFFBOARD is main mode 6 in bits 16-23; AUTO.LOITER is main 4, sub 3.
        assert_eq!(Autopilot::Px4.custom_mode(Mode::Offboard), 6 << 16);
        assert_eq!(Autopilot::Px4.custom_mode(Mode::Hold), (4 << 16) | (3 << 24));
        assert_eq!(Autopilot::ArduPilot.custom_mode(Mode::Offboard), 4);
    }
}
