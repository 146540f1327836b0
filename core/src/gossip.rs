//! What the companions gossip to each other over the radio, beside their positions: the
//! swarm status ([`status`]), the silent plan, silent-vehicle reports and radio-floor shares.
//! Each is a MAVLink 2 `V2_EXTENSION` (id 248) with its own `message_type` (in the range the
//! MAVLink spec leaves for local use), addressed to everyone (target 0/0/0).

pub mod status;

pub use status::{
    MESSAGE_TYPE, NO_NEWS, PAGE_AGES, PAGE_OCCUPANTS, PAGED_MAX, PAGED_VERSION, Page, StatusError,
    SwarmStatus, VACANT, VERSION, WHOLE_MAX, WHOLE_SENT_MAX, far_news_age_s, occupant_digest,
};

use crate::proto::MavMessage;
use mavlink::dialects::ardupilotmega::V2_EXTENSION_DATA;

/// `V2_EXTENSION.message_type` of the silent plan ([`SilentPlan`]).
pub const PLAN_MESSAGE_TYPE: u16 = 0x8C40;
/// Silent plan payload version.
pub const PLAN_VERSION: u8 = 1;

/// What a vehicle's FC does if its companion falls silent, and where its home is: sent by
/// every companion every few seconds, so that the others can predict where a vehicle whose
/// companion died will go (`agent::ghosts`, docs/algorithm.md §3.22). Its own
/// `V2_EXTENSION` (the swarm status goes at the peer rate; this changes once a flight).
///
/// | bytes | field |
/// |---|---|
/// | 0 | version (1) |
/// | 1 | action: 0 unknown, 1 stays where it stops (hold, land), 2 returns home |
/// | 2 | flags: bit 0 = home known |
/// | 4-7 | setpoint age at which the FC takes over, s (f32; < 0 unknown) |
/// | 8-11 | hold before the action, s (f32; < 0 unknown) |
/// | 12-15 | return speed, m/s (f32; < 0 unknown) |
/// | 16-19, 20-23 | home north, east in the mission's local frame, m (f32) |
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SilentPlan {
    /// Where the vehicle goes (None: not read from its FC).
    pub action: Option<crate::fc_session::SilentAction>,
    /// `COM_OF_LOSS_T` / `GUID_TIMEOUT`, s.
    pub loss_s: Option<f64>,
    /// Hold before the action, s (0: PX4's offboard-loss action starts at once).
    pub delay_s: Option<f64>,
    /// `MPC_XY_CRUISE`, m/s.
    pub return_speed: Option<f64>,
    /// Its FC's home (HOME_POSITION), local NED of the mission origin, m.
    pub home: Option<crate::geo::Ne>,
}

impl SilentPlan {
    /// The `V2_EXTENSION` carrying this plan, to everyone.
    pub fn to_message(&self) -> MavMessage {
        use crate::fc_session::SilentAction;
        let mut p = [0u8; 249];
        p[0] = PLAN_VERSION;
        p[1] = match self.action {
            None => 0,
            Some(SilentAction::Hold) => 1,
            Some(SilentAction::Return) => 2,
        };
        p[2] = u8::from(self.home.is_some());
        let f = |v: Option<f64>| v.map_or(-1.0f32, |v| v as f32).to_le_bytes();
        p[4..8].copy_from_slice(&f(self.loss_s));
        p[8..12].copy_from_slice(&f(self.delay_s));
        p[12..16].copy_from_slice(&f(self.return_speed));
        let h = self.home.unwrap_or_default();
        p[16..20].copy_from_slice(&(h.x as f32).to_le_bytes());
        p[20..24].copy_from_slice(&(h.y as f32).to_le_bytes());
        MavMessage::V2_EXTENSION(V2_EXTENSION_DATA {
            message_type: PLAN_MESSAGE_TYPE,
            target_network: 0,
            target_system: 0,
            target_component: 0,
            payload: p,
        })
    }

    /// Decodes and validates a plan: times within PX4's ranges (60 s, 25 s), a speed up to
    /// 50 m/s, a home within 100 km of the origin.
    pub fn from_extension(d: &V2_EXTENSION_DATA) -> Result<Self, StatusError> {
        use crate::fc_session::SilentAction;
        if d.message_type != PLAN_MESSAGE_TYPE {
            return Err(StatusError::NotStatus);
        }
        let p = &d.payload;
        if p[0] != PLAN_VERSION {
            return Err(StatusError::Version(p[0]));
        }
        let f = |i: usize| f64::from(f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]));
        let opt = |i: usize, max: f64| -> Result<Option<f64>, StatusError> {
            let v = f(i);
            match v {
                v if !v.is_finite() || v > max => Err(StatusError::BadValue),
                v if v < 0.0 => Ok(None),
                v => Ok(Some(v)),
            }
        };
        let action = match p[1] {
            0 => None,
            1 => Some(SilentAction::Hold),
            2 => Some(SilentAction::Return),
            _ => return Err(StatusError::BadValue),
        };
        let home = if p[2] & 1 == 1 {
            let (n, e) = (f(16), f(20));
            if !(n.is_finite() && e.is_finite() && n.abs() <= 1e5 && e.abs() <= 1e5) {
                return Err(StatusError::BadValue);
            }
            Some(crate::geo::ne(n, e))
        } else {
            None
        };
        Ok(Self {
            action,
            loss_s: opt(4, 60.0)?,
            delay_s: opt(8, 25.0)?,
            return_speed: opt(12, 50.0)?,
            home,
        })
    }
}

/// `V2_EXTENSION.message_type` of a silent-vehicle report ([`SilentReport`]).
pub const SILENT_MESSAGE_TYPE: u16 = 0x8C41;
/// Silent-vehicle report payload version.
pub const SILENT_VERSION: u8 = 1;

/// A vehicle that a companion takes for silent in the air, and where it keeps clear of it:
/// sent every few seconds while it does, so that the vehicles that never heard the silent
/// one directly (its news reached them through relays only, which carry no position) keep
/// clear of it too (`agent::ghosts`, docs/algorithm.md §3.22). Relayed on by those that
/// adopt it.
///
/// | bytes | field |
/// |---|---|
/// | 0 | version (1) |
/// | 1 | the silent vehicle's system id |
/// | 2 | flags: bit 0 = its FC returns home (bytes 32-47 hold the plan) |
/// | 3 | its bank (`swarm_id`; 0 in a formation of at most 254 vehicles) |
/// | 4-7, 8-11 | where it was last heard: north, east, m (f32) |
/// | 12-15, 16-19 | its farthest stop point: north, east, m (f32) |
/// | 20-23 | half-width around that segment, m (f32) |
/// | 24-27 | time since the reporter's source last heard it, s (f32) |
/// | 28-31 | time since the latest news of it, s (f32) |
/// | 32-35, 36-39 | home north, east, m (f32) |
/// | 40-43 | return speed, m/s (f32) |
/// | 44-47 | from its last frame to its departure home, s (f32) |
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SilentReport {
    /// The silent vehicle.
    pub id: crate::swarm_id::SwarmId,
    /// Where it was last heard and its farthest stop point, local NED, m.
    pub segment: (crate::geo::Ne, crate::geo::Ne),
    /// How far from the segment it can be, m.
    pub half_width: f64,
    /// Since its last frame (heard by the vehicle that first took it for silent), s.
    pub since_s: f64,
    /// Since the latest news of it, s.
    pub since_news_s: f64,
    /// Its FC returns home: (home, speed m/s, departure after its last frame s).
    pub returns: Option<(crate::geo::Ne, f64, f64)>,
}

/// Largest half-width a report may give, m.
pub const SILENT_MAX_WIDTH_M: f64 = 100.0;
/// Longest segment a report may give, m.
pub const SILENT_MAX_LENGTH_M: f64 = 2000.0;

impl SilentReport {
    /// The `V2_EXTENSION` carrying this report, to everyone.
    pub fn to_message(&self) -> MavMessage {
        let mut p = [0u8; 249];
        p[0] = SILENT_VERSION;
        p[1] = self.id.sysid();
        p[2] = u8::from(self.returns.is_some());
        p[3] = self.id.bank();
        let mut put = |i: usize, v: f64| p[i..i + 4].copy_from_slice(&(v as f32).to_le_bytes());
        let (a, b) = self.segment;
        for (i, v) in [
            (4, a.x),
            (8, a.y),
            (12, b.x),
            (16, b.y),
            (20, self.half_width),
            (24, self.since_s),
            (28, self.since_news_s),
        ] {
            put(i, v);
        }
        if let Some((home, speed, depart)) = self.returns {
            for (i, v) in [(32, home.x), (36, home.y), (40, speed), (44, depart)] {
                put(i, v);
            }
        }
        MavMessage::V2_EXTENSION(V2_EXTENSION_DATA {
            message_type: SILENT_MESSAGE_TYPE,
            target_network: 0,
            target_system: 0,
            target_component: 0,
            payload: p,
        })
    }

    /// Decodes and validates a report: positions within 100 km of the origin, a half-width
    /// up to [`SILENT_MAX_WIDTH_M`], a segment up to [`SILENT_MAX_LENGTH_M`], times up to an
    /// hour, a return up to 50 m/s after at most 120 s.
    pub fn from_extension(d: &V2_EXTENSION_DATA) -> Result<Self, StatusError> {
        if d.message_type != SILENT_MESSAGE_TYPE {
            return Err(StatusError::NotStatus);
        }
        let p = &d.payload;
        if p[0] != SILENT_VERSION {
            return Err(StatusError::Version(p[0]));
        }
        let f = |i: usize| f64::from(f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]));
        let within = |i: usize, lo: f64, hi: f64| -> Result<f64, StatusError> {
            let v = f(i);
            (v.is_finite() && (lo..=hi).contains(&v))
                .then_some(v)
                .ok_or(StatusError::BadValue)
        };
        let at = |i: usize| -> Result<crate::geo::Ne, StatusError> {
            Ok(crate::geo::ne(
                within(i, -1e5, 1e5)?,
                within(i + 4, -1e5, 1e5)?,
            ))
        };
        let (a, b) = (at(4)?, at(12)?);
        let id = crate::swarm_id::SwarmId::new(p[3], p[1]).ok_or(StatusError::BadValue)?;
        if (b - a).norm() > SILENT_MAX_LENGTH_M || p[2] > 1 {
            return Err(StatusError::BadValue);
        }
        let returns = if p[2] == 1 {
            Some((at(32)?, within(40, 0.0, 50.0)?, within(44, 0.0, 120.0)?))
        } else {
            None
        };
        Ok(Self {
            id,
            segment: (a, b),
            half_width: within(20, 0.1, SILENT_MAX_WIDTH_M)?,
            since_s: within(24, 0.0, 3600.0)?,
            since_news_s: within(28, 0.0, 3600.0)?,
            returns,
        })
    }
}

/// `V2_EXTENSION.message_type` of a floor share ([`FloorShare`]).
pub const FLOOR_MESSAGE_TYPE: u16 = 0x8C42;
/// Floor share payload version.
pub const FLOOR_VERSION: u8 = 1;

/// A sender's noise-plus-interference floor where it measured it: the swarm status's radio
/// part, sent once a second by a companion that senses the interference (`[mission]
/// sense_interference`), from which every member builds the same interference map
/// (`crate::radiomap`, docs/algorithm.md §3.26). Apart from the status, which has no room
/// left at [`MAX_VEHICLES`].
///
/// | bytes | field |
/// |---|---|
/// | 0 | version (1) |
/// | 1-2 | floor, 0.1 dBm (i16) |
/// | 3 | its spread, 0.1 dB (u8, saturating) |
/// | 4-7, 8-11 | where: north, east, m (f32, the mission's local frame) |
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorShare {
    /// Floor, dBm.
    pub floor_dbm: f64,
    /// Its spread, dB.
    pub spread_db: f64,
    /// Where it was measured, local NED, m.
    pub pos: crate::geo::Ne,
}

/// Floors a share may give, dBm: from below any receiver's thermal noise to a transmitter
/// beside the antenna.
pub const FLOOR_RANGE_DBM: (f64, f64) = (-150.0, 0.0);

impl FloorShare {
    /// The `V2_EXTENSION` carrying this share, to everyone.
    pub fn to_message(&self) -> MavMessage {
        let mut p = [0u8; 249];
        p[0] = FLOOR_VERSION;
        let f = (self.floor_dbm * 10.0).round().clamp(-32768.0, 32767.0) as i16;
        p[1..3].copy_from_slice(&f.to_le_bytes());
        p[3] = (self.spread_db * 10.0).round().clamp(0.0, 255.0) as u8;
        p[4..8].copy_from_slice(&(self.pos.x as f32).to_le_bytes());
        p[8..12].copy_from_slice(&(self.pos.y as f32).to_le_bytes());
        MavMessage::V2_EXTENSION(V2_EXTENSION_DATA {
            message_type: FLOOR_MESSAGE_TYPE,
            target_network: 0,
            target_system: 0,
            target_component: 0,
            payload: p,
        })
    }

    /// Decodes and validates a share: a floor in [`FLOOR_RANGE_DBM`], a place within 100 km
    /// of the origin.
    pub fn from_extension(d: &V2_EXTENSION_DATA) -> Result<Self, StatusError> {
        if d.message_type != FLOOR_MESSAGE_TYPE {
            return Err(StatusError::NotStatus);
        }
        let p = &d.payload;
        if p[0] != FLOOR_VERSION {
            return Err(StatusError::Version(p[0]));
        }
        let floor_dbm = f64::from(i16::from_le_bytes([p[1], p[2]])) / 10.0;
        let f = |i: usize| f64::from(f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]));
        let pos = crate::geo::ne(f(4), f(8));
        let inside = |v: f64| v.is_finite() && v.abs() <= 1e5;
        if !((FLOOR_RANGE_DBM.0..=FLOOR_RANGE_DBM.1).contains(&floor_dbm)
            && inside(pos.x)
            && inside(pos.y))
        {
            return Err(StatusError::BadValue);
        }
        Ok(Self {
            floor_dbm,
            spread_db: f64::from(p[3]) / 10.0,
            pos,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::proto::{self, MavHeader};
    use crate::swarm_id::SwarmId;

    #[test]
    fn a_silent_plan_round_trips_and_bad_values_are_refused() {
        use crate::fc_session::SilentAction;
        let plan = SilentPlan {
            action: Some(SilentAction::Return),
            loss_s: Some(1.0),
            delay_s: Some(5.0),
            return_speed: None,
            home: Some(crate::geo::ne(-40.0, 12.5)),
        };
        let mut buf = Vec::new();
        proto::encode(MavHeader::default(), &plan.to_message(), &mut buf);
        let (f, _) = proto::decode(&buf).unwrap();
        let MavMessage::V2_EXTENSION(mut d) = f.msg else {
            panic!("{:?}", f.msg)
        };
        assert_eq!(SilentPlan::from_extension(&d).unwrap(), plan);
        // Not a status; a status is not a plan.
        assert_eq!(
            SwarmStatus::from_extension(&d, 5),
            Err(StatusError::NotStatus)
        );
        for (at, v) in [(4, f32::NAN), (8, 26.0), (16, 2e5)] {
            let mut bad = d.clone();
            bad.payload[at..at + 4].copy_from_slice(&v.to_le_bytes());
            assert_eq!(
                SilentPlan::from_extension(&bad),
                Err(StatusError::BadValue),
                "{at}"
            );
        }
        d.payload[1] = 7;
        assert_eq!(SilentPlan::from_extension(&d), Err(StatusError::BadValue));
    }

    #[test]
    fn a_silent_report_round_trips_and_refuses_what_no_vehicle_could_be() {
        let r = SilentReport {
            id: SwarmId::from(1u8),
            segment: (crate::geo::ne(31.0, 946.0), crate::geo::ne(45.0, 1037.0)),
            half_width: 7.5,
            since_s: 2.5,
            since_news_s: 2.0,
            returns: Some((crate::geo::ne(0.0, 51.0), 5.0, 1.0)),
        };
        let MavMessage::V2_EXTENSION(d) = r.to_message() else {
            unreachable!()
        };
        assert_eq!(SilentReport::from_extension(&d).unwrap(), r);
        let hold = SilentReport { returns: None, ..r };
        let MavMessage::V2_EXTENSION(dh) = hold.to_message() else {
            unreachable!()
        };
        assert_eq!(SilentReport::from_extension(&dh).unwrap(), hold);
        // Another bank's vehicle (`swarm_id`) keeps its bank; there is no bank 4.
        let far = SilentReport {
            id: SwarmId::try_from(775u16).unwrap(),
            ..r
        };
        let MavMessage::V2_EXTENSION(mut df) = far.to_message() else {
            unreachable!()
        };
        assert_eq!(SilentReport::from_extension(&df).unwrap(), far);
        df.payload[3] = 4;
        assert_eq!(
            SilentReport::from_extension(&df),
            Err(StatusError::BadValue)
        );
        assert_eq!(SilentPlan::from_extension(&d), Err(StatusError::NotStatus));
        // A NaN, a disc wider than 100 m, a segment of 3 km, an hour and more, 60 m/s.
        for (at, v) in [
            (4, f32::NAN),
            (20, 150.0),
            (12, 3000.0),
            (24, 4000.0),
            (40, 60.0),
        ] {
            let mut bad = d.clone();
            bad.payload[at..at + 4].copy_from_slice(&v.to_le_bytes());
            assert_eq!(
                SilentReport::from_extension(&bad),
                Err(StatusError::BadValue),
                "{at}"
            );
        }
        let mut bad = d.clone();
        bad.payload[1] = 0;
        assert_eq!(
            SilentReport::from_extension(&bad),
            Err(StatusError::BadValue)
        );
    }

    #[test]
    fn a_floor_share_round_trips_and_bad_values_are_refused() {
        let share = FloorShare {
            floor_dbm: -87.3,
            spread_db: 1.2,
            pos: crate::geo::ne(-120.5, 640.25),
        };
        let MavMessage::V2_EXTENSION(d) = share.to_message() else {
            panic!("not an extension");
        };
        assert_eq!(FloorShare::from_extension(&d), Ok(share));
        let mut bad = d.clone();
        bad.payload[1..3].copy_from_slice(&100i16.to_le_bytes());
        assert_eq!(FloorShare::from_extension(&bad), Err(StatusError::BadValue));
        let mut far = d.clone();
        far.payload[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
        assert_eq!(FloorShare::from_extension(&far), Err(StatusError::BadValue));
        let mut other = d;
        other.payload[0] = 9;
        assert_eq!(
            FloorShare::from_extension(&other),
            Err(StatusError::Version(9))
        );
    }
}
