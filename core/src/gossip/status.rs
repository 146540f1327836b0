//! The swarm status every companion broadcasts to its peers at the peer rate, so that each
//! daemon can run the self-repair (Sec. 3.3) and keep its copy of the virtual leader on the
//! same shared state.
//!
//! Carried in a MAVLink 2 `V2_EXTENSION` (id 248) with `message_type` [`MESSAGE_TYPE`] (in
//! the range the MAVLink spec leaves for local use), addressed to everyone (target 0/0/0).
//! Two layouts, little-endian, with the same first 16 bytes:
//!
//! | bytes | field |
//! |---|---|
//! | 0 | version: 1 whole, 2 paged |
//! | 1 | flags: bit 0 = the formation has started, bit 1 = the sender flies it, bit 2 = its vehicle is adrift (does not follow its setpoints), bit 3 = its assignment is frozen at the target |
//! | 2-3 | assignment epoch (u16, wraps) |
//! | 4-7 | leader progress sigma along the route, m (f32) |
//! | 8-11 | leader speed, m/s (f32) |
//! | 12-15 | formation scale s (f32) |
//!
//! **Whole (version 1)**, for formations of up to [`WHOLE_MAX`] vehicles: every vehicle in
//! every status. Agents send it up to [`WHOLE_SENT_MAX`] vehicles, where it is the smaller.
//!
//! | bytes | field |
//! |---|---|
//! | 16 | n, the number of vehicles (<= [`WHOLE_MAX`]) |
//! | 17 .. 17+n | age of the sender's latest news of each vehicle, 0.1 s (255 = none) |
//! | 17+n .. 17+2n | vehicle in each slot by the sender's assignment (255 = vacant) |
//!
//! **Paged (version 2)**, for any formation up to [`PAGED_MAX`] vehicles: a status carries a
//! page of the news, the next one along in each status (a cursor that wraps), and a page of
//! the occupant list only while some peer was lately heard with an assignment other than
//! the sender's (a different [`occupant_digest`]). So a status is at most 249 bytes whatever
//! the formation's size, and the news of each vehicle is relayed once every
//! ceil(n / [`PAGE_AGES`]) peer periods per hop.
//!
//! | bytes | field |
//! |---|---|
//! | 16-17 | n, the number of vehicles (u16) |
//! | 18-21 | [`occupant_digest`] of the sender's whole occupant list (u32) |
//! | 22-23, 24 | first vehicle and count of the ages (count <= [`PAGE_AGES`]) |
//! | 25-26, 27 | first slot and count of the occupants (count <= [`PAGE_OCCUPANTS`]) |
//! | 28 .. 28+a | ages, as in version 1 |
//! | 28+a .. 28+a+2b | vehicle in each slot (u16, 65535 = vacant) |
//!
//! Ages, not timestamps: daemons do not share a clock. A relayed age is rounded up and one
//! unit (0.1 s) is added for the time in flight, so along any loop of relays it only grows, and news
//! of a vehicle that went silent cannot circulate for ever.

use crate::proto::MavMessage;
use mavlink::dialects::ardupilotmega::V2_EXTENSION_DATA;

/// `V2_EXTENSION.message_type` of the swarm status.
pub const MESSAGE_TYPE: u16 = 0x8C3F;
/// Payload version of the whole status.
pub const VERSION: u8 = 1;
/// Payload version of the paged status.
pub const PAGED_VERSION: u8 = 2;
/// Largest formation the whole status describes: (249 - 17) / 2.
pub const WHOLE_MAX: usize = 116;
/// Largest formation the agent sends the whole status for: where it is no larger than a
/// page without occupants (17 + 2n <= 28 + n). Larger formations page.
pub const WHOLE_SENT_MAX: usize = 11;
/// Largest formation the paged status describes (its counts are u16; 65535 is vacant).
pub const PAGED_MAX: usize = 65_535;
/// Bytes before a paged status's ages.
const PAGE_HEADER: usize = 28;
/// Ages in a paged status without occupants: every byte after the header.
pub const PAGE_AGES: usize = 249 - PAGE_HEADER;
/// Occupants in a paged status that carries them (it then has room for
/// `PAGE_AGES - 2 * PAGE_OCCUPANTS` ages).
pub const PAGE_OCCUPANTS: usize = 50;
/// Age value meaning "no news".
pub const NO_NEWS: u8 = 255;
/// Slot value meaning "vacant".
pub const VACANT: u16 = u16::MAX;
/// "Vacant" in the whole status's one-byte occupant list.
const VACANT_BYTE: u8 = 255;

/// Where a paged status's pieces sit in the formation (a whole status has none).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Page {
    /// Number of vehicles in the formation.
    pub n: usize,
    /// Vehicle of the first age in [`SwarmStatus::ages_ds`].
    pub ages_from: usize,
    /// Slot of the first entry in [`SwarmStatus::occupant`].
    pub occupant_from: usize,
    /// [`occupant_digest`] of the sender's whole occupant list.
    pub digest: u32,
}

/// A decoded swarm status.
#[derive(Debug, Clone, PartialEq)]
pub struct SwarmStatus {
    /// The sender's formation has started (its start gate opened).
    pub started: bool,
    /// The sender flies the formation (its session is Flying: not holding for a pilot, not
    /// ended, not lost its FC).
    pub flying: bool,
    /// The sender's vehicle does not follow its setpoints (`follow`): it is pushed off
    /// course, and its acceleration is taken to last.
    pub adrift: bool,
    /// The sender's assignment is frozen: its leader reached the target, or it heard a peer
    /// say so near it (`agent::reassign`). Vehicles then end their missions one by one,
    /// and are not repaired around.
    pub arrived: bool,
    /// Assignment epoch.
    pub epoch: u16,
    /// Leader progress along the route, m.
    pub sigma: f32,
    /// Leader speed, m/s.
    pub speed: f32,
    /// Formation scale.
    pub scale: f32,
    /// Age of the sender's latest news of each vehicle (from `page.ages_from`), 0.1 s
    /// ([`NO_NEWS`] = none).
    pub ages_ds: Vec<u8>,
    /// Vehicle in each slot (from `page.occupant_from`; [`VACANT`] = none).
    pub occupant: Vec<u16>,
    /// None: the whole formation (version 1). Some: a page of it (version 2).
    pub page: Option<Page>,
}

/// Why a status payload was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum StatusError {
    /// Not a swarm status (another `message_type`).
    #[error("not a swarm status")]
    NotStatus,
    /// Unknown payload version.
    #[error("unknown swarm status version {0}")]
    Version(u8),
    /// The vehicle count does not match this formation, or does not fit.
    #[error("swarm status for {0} vehicles")]
    Count(usize),
    /// A float is NaN or infinite, a page does not fit, or a slot names no vehicle.
    #[error("swarm status has a bad value")]
    BadValue,
}

/// FNV-1a over an occupant list's u16 entries (little-endian): what a paged status says
/// of the sender's assignment, so that a receiver can tell whether it agrees without the
/// list.
pub fn occupant_digest(occupant: &[u16]) -> u32 {
    let mut h: u32 = 0x811c_9dc5;
    for b in occupant.iter().flat_map(|v| v.to_le_bytes()) {
        h ^= u32::from(b);
        h = h.wrapping_mul(0x0100_0193);
    }
    h
}

impl SwarmStatus {
    /// The number of vehicles: the page's, or the whole list's.
    pub fn n(&self) -> usize {
        self.page.map_or(self.ages_ds.len(), |p| p.n)
    }

    /// Vehicle of the first entry of `ages_ds`.
    pub fn ages_from(&self) -> usize {
        self.page.map_or(0, |p| p.ages_from)
    }

    /// The `V2_EXTENSION` carrying this status. A whole status of more than
    /// [`WHOLE_MAX`] vehicles, or a page that does not fit, is truncated (the agent pages
    /// formations larger than that, within the budget).
    pub fn to_message(&self) -> MavMessage {
        let mut p = [0u8; 249];
        p[1] = u8::from(self.started)
            | u8::from(self.flying) << 1
            | u8::from(self.adrift) << 2
            | u8::from(self.arrived) << 3;
        p[2..4].copy_from_slice(&self.epoch.to_le_bytes());
        p[4..8].copy_from_slice(&self.sigma.to_le_bytes());
        p[8..12].copy_from_slice(&self.speed.to_le_bytes());
        p[12..16].copy_from_slice(&self.scale.to_le_bytes());
        match self.page {
            None => {
                let n = self.ages_ds.len().min(self.occupant.len()).min(WHOLE_MAX);
                p[0] = VERSION;
                p[16] = n as u8;
                p[17..17 + n].copy_from_slice(&self.ages_ds[..n]);
                for (b, &v) in p[17 + n..17 + 2 * n].iter_mut().zip(&self.occupant) {
                    *b = if v == VACANT { VACANT_BYTE } else { v as u8 };
                }
            }
            Some(page) => {
                let b = self.occupant.len().min(PAGE_OCCUPANTS);
                let a = self.ages_ds.len().min(PAGE_AGES - 2 * b);
                p[0] = PAGED_VERSION;
                p[16..18].copy_from_slice(&(page.n.min(PAGED_MAX) as u16).to_le_bytes());
                p[18..22].copy_from_slice(&page.digest.to_le_bytes());
                p[22..24].copy_from_slice(&(page.ages_from as u16).to_le_bytes());
                p[24] = a as u8;
                p[25..27].copy_from_slice(&(page.occupant_from as u16).to_le_bytes());
                p[27] = b as u8;
                p[PAGE_HEADER..PAGE_HEADER + a].copy_from_slice(&self.ages_ds[..a]);
                let at = PAGE_HEADER + a;
                for (c, v) in p[at..at + 2 * b].chunks_exact_mut(2).zip(&self.occupant) {
                    c.copy_from_slice(&v.to_le_bytes());
                }
            }
        }
        MavMessage::V2_EXTENSION(V2_EXTENSION_DATA {
            message_type: MESSAGE_TYPE,
            target_network: 0,
            target_system: 0,
            target_component: 0,
            payload: p,
        })
    }

    /// Decodes and validates a status (either version) for a formation of `n` vehicles.
    pub fn from_extension(d: &V2_EXTENSION_DATA, n: usize) -> Result<Self, StatusError> {
        if d.message_type != MESSAGE_TYPE {
            return Err(StatusError::NotStatus);
        }
        let p = &d.payload;
        let f = |i: usize| f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
        let u16_at = |i: usize| usize::from(u16::from_le_bytes([p[i], p[i + 1]]));
        let (sigma, speed, scale) = (f(4), f(8), f(12));
        let (ages_ds, occupant, page) = match p[0] {
            VERSION => {
                let count = usize::from(p[16]);
                if count != n || count > WHOLE_MAX {
                    return Err(StatusError::Count(count));
                }
                let occupant: Vec<u16> = p[17 + n..17 + 2 * n]
                    .iter()
                    .map(|&v| {
                        if v == VACANT_BYTE {
                            VACANT
                        } else {
                            u16::from(v)
                        }
                    })
                    .collect();
                (p[17..17 + n].to_vec(), occupant, None)
            }
            PAGED_VERSION => {
                let count = u16_at(16);
                if count != n {
                    return Err(StatusError::Count(count));
                }
                let (ages_from, a) = (u16_at(22), usize::from(p[24]));
                let (occupant_from, b) = (u16_at(25), usize::from(p[27]));
                if b > PAGE_OCCUPANTS
                    || a > PAGE_AGES - 2 * b
                    || ages_from + a > n
                    || occupant_from + b > n
                {
                    return Err(StatusError::BadValue);
                }
                let at = PAGE_HEADER + a;
                let occupant = p[at..at + 2 * b]
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect();
                let page = Page {
                    n,
                    ages_from,
                    occupant_from,
                    digest: u32::from_le_bytes([p[18], p[19], p[20], p[21]]),
                };
                (p[PAGE_HEADER..at].to_vec(), occupant, Some(page))
            }
            v => return Err(StatusError::Version(v)),
        };
        if !(sigma.is_finite() && speed.is_finite() && scale.is_finite()) {
            return Err(StatusError::BadValue);
        }
        if occupant.iter().any(|&v| v != VACANT && usize::from(v) >= n) {
            return Err(StatusError::BadValue);
        }
        Ok(Self {
            started: p[1] & 1 != 0,
            flying: p[1] & 2 != 0,
            adrift: p[1] & 4 != 0,
            arrived: p[1] & 8 != 0,
            epoch: u16::from_le_bytes([p[2], p[3]]),
            sigma,
            speed,
            scale,
            ages_ds,
            occupant,
            page,
        })
    }
}

/// How old news of a vehicle on the far side of a formation of `n` vehicles arrives, at
/// least, s: the relays across its extent (`extent_m`, each at most `rc_m`), each waiting
/// for the next status that carries that vehicle, one every ceil(n / [`PAGE_AGES`]) peer
/// periods (`peer_hz`) above [`WHOLE_SENT_MAX`] vehicles, every period below. Measured
/// ages run higher (13-16.7 s against this 10.0 s in the 250-vehicle line, docs/scale.md).
/// Above the largest age a status can carry (25.4 s), the far side is never heard.
pub fn far_news_age_s(n: usize, extent_m: f64, rc_m: f64, peer_hz: f64) -> f64 {
    let pages = if n > WHOLE_SENT_MAX {
        n.div_ceil(PAGE_AGES)
    } else {
        1
    };
    (extent_m / rc_m).max(0.0) * pages as f64 / peer_hz
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::proto::{self, MavHeader};

    fn status() -> SwarmStatus {
        SwarmStatus {
            started: true,
            flying: true,
            adrift: false,
            arrived: false,
            epoch: 3,
            sigma: 412.5,
            speed: 9.75,
            scale: 0.5,
            ages_ds: vec![0, 1, 255, 12, 0],
            occupant: vec![1, 3, 2, VACANT, 4],
            page: None,
        }
    }

    fn through_a_frame(s: &SwarmStatus, n: usize) -> Result<SwarmStatus, StatusError> {
        let mut buf = Vec::new();
        proto::encode(MavHeader::default(), &s.to_message(), &mut buf);
        let (f, _) = proto::decode(&buf).unwrap();
        let MavMessage::V2_EXTENSION(d) = f.msg else {
            panic!("{:?}", f.msg)
        };
        SwarmStatus::from_extension(&d, n)
    }

    #[test]
    fn round_trips_through_an_encoded_frame() {
        let s = status();
        assert_eq!(through_a_frame(&s, 5).unwrap(), s);
    }

    #[test]
    fn a_page_of_a_large_formation_round_trips_and_fits_one_frame() {
        let n = 1000;
        let occupant: Vec<u16> = (0..n as u16).rev().collect();
        let digest = occupant_digest(&occupant);
        for (ages, occupants) in [(PAGE_AGES, 0), (PAGE_AGES - 2 * PAGE_OCCUPANTS, 50)] {
            let s = SwarmStatus {
                ages_ds: (0..ages).map(|i| (i % 250) as u8).collect(),
                occupant: occupant[900..900 + occupants].to_vec(),
                page: Some(Page {
                    n,
                    ages_from: 700,
                    occupant_from: 900,
                    digest,
                }),
                ..status()
            };
            assert_eq!(through_a_frame(&s, n).unwrap(), s);
            assert_eq!(through_a_frame(&s, n - 1), Err(StatusError::Count(n)));
        }
        // A whole status still decodes beside paged ones.
        assert_eq!(through_a_frame(&status(), 5).unwrap(), status());
    }

    #[test]
    fn a_page_that_does_not_fit_its_formation_is_refused() {
        let page = Page {
            n: 300,
            ages_from: 250,
            occupant_from: 0,
            digest: 1,
        };
        let s = SwarmStatus {
            ages_ds: vec![0; 60],
            occupant: vec![],
            page: Some(page),
            ..status()
        };
        // 250 + 60 > 300.
        assert_eq!(through_a_frame(&s, 300), Err(StatusError::BadValue));
        let s = SwarmStatus {
            ages_ds: vec![0; 50],
            occupant: vec![300],
            ..s
        };
        // Slot 0 names vehicle 300 of 300.
        assert_eq!(through_a_frame(&s, 300), Err(StatusError::BadValue));
        let MavMessage::V2_EXTENSION(mut d) = SwarmStatus {
            occupant: vec![VACANT],
            ..s
        }
        .to_message() else {
            unreachable!()
        };
        assert!(SwarmStatus::from_extension(&d, 300).is_ok());
        d.payload[27] = 51;
        assert_eq!(
            SwarmStatus::from_extension(&d, 300),
            Err(StatusError::BadValue)
        );
    }

    #[test]
    fn the_digest_tells_lists_apart() {
        let a: Vec<u16> = vec![0, 1, 2, VACANT];
        let mut b = a.clone();
        b.swap(1, 2);
        assert_ne!(occupant_digest(&a), occupant_digest(&b));
        assert_eq!(occupant_digest(&a), occupant_digest(&a.clone()));
    }

    #[test]
    fn rejects_other_types_versions_counts_and_bad_values() {
        let MavMessage::V2_EXTENSION(mut d) = status().to_message() else {
            unreachable!()
        };
        assert_eq!(
            SwarmStatus::from_extension(&d, 4),
            Err(StatusError::Count(5))
        );
        d.payload[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
        assert_eq!(
            SwarmStatus::from_extension(&d, 5),
            Err(StatusError::BadValue)
        );
        let MavMessage::V2_EXTENSION(mut d) = status().to_message() else {
            unreachable!()
        };
        d.payload[17 + 5] = 9;
        assert_eq!(
            SwarmStatus::from_extension(&d, 5),
            Err(StatusError::BadValue)
        );
        d.payload[0] = 3;
        assert_eq!(
            SwarmStatus::from_extension(&d, 5),
            Err(StatusError::Version(3))
        );
        d.message_type = 1;
        assert_eq!(
            SwarmStatus::from_extension(&d, 5),
            Err(StatusError::NotStatus)
        );
    }

    #[test]
    fn far_news_of_a_long_line_is_older_than_a_status_can_say() {
        // The 250-vehicle line (9960 m, R_c 198.3 m, two pages): about 10 s.
        let line250 = far_news_age_s(250, 9960.0, 198.3, 10.0);
        assert!((9.9..10.2).contains(&line250), "{line250}");
        // The 1000-vehicle line: five pages, 40 km: about 100 s, beyond 25.4 s.
        assert!(far_news_age_s(1000, 39_960.0, 198.3, 10.0) > 100.0);
        // The 1000-vehicle grid (about 1.8 km across): under 5 s.
        assert!(far_news_age_s(1000, 1760.0, 198.3, 10.0) < 5.0);
    }
}
