//! The ingest path from bytes to the agent's validated state, in the order the daemon
//! runs it: decode (CRC, framing, known ids), verify the signature when signing is on
//! ([`PeerGate`], on the link's receive thread), then the agent's boundary checks
//! (`Agent::accept_peer` / `Agent::accept_fc`, on the control task). Every refusal is
//! counted at the step that refused it.
//!
//! [`exercise`] drives the whole path from one byte string; it is what the `ingest` fuzz
//! target runs, and what the bounded property test in the normal test suite runs on
//! seeded random and mutated inputs.

use crate::agent::Agent;
use crate::proto::{self, DecodeStats, Frame};
use crate::signing::Verifier;

/// What the peer link lets through to the agent.
#[derive(Debug, Default)]
pub struct PeerGate {
    /// What the decoder saw.
    pub decode: DecodeStats,
    /// The formation key's verifier; None when signing is off.
    pub verifier: Option<Verifier>,
}

impl PeerGate {
    /// A gate with signing on (`Some`) or off.
    pub fn new(verifier: Option<Verifier>) -> Self {
        Self {
            decode: DecodeStats::default(),
            verifier,
        }
    }

    /// Decodes every frame of `datagram` and hands on those that pass the signature
    /// check, `now` being the receive time in signing timestamp units
    /// (`signing::timestamp_of_unix_us`). Returns the bytes consumed (a truncated frame at
    /// the end is left, see `proto::decode_all`).
    pub fn admit(&mut self, datagram: &[u8], now: u64, mut on_frame: impl FnMut(Frame)) -> usize {
        let verifier = &mut self.verifier;
        proto::decode_all_raw(datagram, &mut self.decode, |f, bytes| match verifier {
            Some(v) => {
                if v.verify(bytes, now).is_ok() {
                    on_frame(f);
                }
            }
            None => on_frame(f),
        })
    }
}

/// Feeds one peer datagram received at agent time `now` (s) and signing time `now_ts`
/// through the gate into the agent.
pub fn peer_datagram(gate: &mut PeerGate, agent: &mut Agent, bytes: &[u8], now: f64, now_ts: u64) {
    gate.admit(bytes, now_ts, |f| {
        agent.handle_peer(now, &f.header, &f.msg);
    });
}

/// Feeds bytes from the FC link received at agent time `now` (s) into the agent.
pub fn fc_bytes(stats: &mut DecodeStats, agent: &mut Agent, bytes: &[u8], now: f64) {
    proto::decode_all(bytes, stats, |f| agent.handle_fc(now, &f.header, &f.msg));
}

pub use fuzzing::exercise;

/// The harness shared by the fuzz target and the bounded property test.
#[doc(hidden)]
pub mod fuzzing {
    use super::*;
    use crate::agent::{AgentConfig, TickResult};
    use crate::formation::{Shape, Topology};
    use crate::geo::{GeoOrigin, ne};
    use crate::law::LawContext;
    use crate::mission::{Controller, Mission};
    use crate::params::{ChannelParams, LawParams};
    use crate::proto::{COMP_AUTOPILOT, COMP_ONBOARD, MavHeader, MavMessage};
    use crate::signing::{Signer, SigningKey};
    use mavlink::dialects::ardupilotmega::{
        GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType,
    };
    use std::sync::{Arc, OnceLock};

    /// The key the harness signs with when a record asks for a signed frame.
    pub const KEY: [u8; 32] = [0x42; 32];
    /// A time in 2027, signing units.
    const TS0: u64 = 38_000_000_000_000;

    fn context() -> Arc<LawContext> {
        static CTX: OnceLock<Arc<LawContext>> = OnceLock::new();
        CTX.get_or_init(|| {
            let m = Mission {
                origin: GeoOrigin::default(),
                altitude_m: 100.0,
                start: ne(0.0, 0.0),
                target: ne(0.0, 500.0),
                uavs: 3,
                shape: Shape::V,
                topology: Topology::Tree,
                spacing_m: 40.0,
                min_spacing_m: 20.0,
                obstacles: vec![],
                interferers: vec![],
                arrival_radius_m: 10.0,
                controller: Controller::Cmufc,
                law: LawParams::default(),
                channel: ChannelParams::default(),
                homes: Vec::new(),
                sense_interference: false,
            };
            Arc::new(LawContext::new(&m).expect("the harness mission is valid"))
        })
        .clone()
    }

    /// A little-endian reader over the input that yields zeros past its end.
    struct Input<'a>(&'a [u8]);
    impl Input<'_> {
        fn take(&mut self, n: usize) -> &[u8] {
            let n = n.min(self.0.len());
            let (a, b) = self.0.split_at(n);
            self.0 = b;
            a
        }
        fn u8(&mut self) -> u8 {
            self.take(1).first().copied().unwrap_or(0)
        }
        fn u16(&mut self) -> u16 {
            u16::from(self.u8()) | (u16::from(self.u8()) << 8)
        }
        fn u32(&mut self) -> u32 {
            u32::from(self.u16()) | (u32::from(self.u16()) << 16)
        }
    }

    /// What one run saw (for the property test's assertions).
    #[derive(Debug, Default, Clone, Copy)]
    pub struct Outcome {
        /// Records fed.
        pub records: usize,
        /// Setpoints computed.
        pub setpoints: usize,
    }

    /// Runs agent 2 of a 3-vehicle formation, with signing on or off (first byte), over
    /// the records of `data`. Each record is a kind byte, a time step (ms) and its body:
    /// raw bytes from a peer or the FC, or a well-formed `GLOBAL_POSITION_INT` or
    /// `HEARTBEAT` built from the input's bytes (valid CRC, optionally signed, so the
    /// agent's checks are reached), possibly cut or bit-flipped. After each record the
    /// agent ticks. Panics only if an invariant breaks: a setpoint that is not finite.
    pub fn exercise(data: &[u8]) -> Outcome {
        let mut inp = Input(data);
        let signing = inp.u8() & 1 == 1;
        let cfg = AgentConfig::new(2u8.into(), [1u8, 2, 3].map(Into::into).to_vec());
        let Ok(mut agent) = Agent::new(context(), cfg) else {
            return Outcome::default();
        };
        let verifier = signing.then(|| Verifier::new(SigningKey::from_bytes(KEY), TS0));
        let mut gate = PeerGate::new(verifier);
        let mut fc_stats = DecodeStats::default();
        let mut signer = Signer::new(SigningKey::from_bytes(KEY), 0, 0);
        let mut now = 0.0f64;
        let mut ts = TS0;
        let mut out = Outcome::default();
        let mut buf = Vec::new();
        // Ready from the start: the start gate opens once the peers say so (heartbeats),
        // so the input reaches the started formation's paths too.
        agent.set_ready(0.0, true);
        while !inp.0.is_empty() && out.records < 4096 {
            out.records += 1;
            let kind = inp.u8();
            let dt_ms = inp.u8();
            now += f64::from(dt_ms) * 1e-3;
            ts += u64::from(dt_ms) * 100;
            buf.clear();
            match kind % 7 {
                0 | 1 => {
                    let n = usize::from(inp.u8());
                    buf.extend_from_slice(inp.take(n));
                }
                k => {
                    let sys = match inp.u8() % 5 {
                        0 => 1,
                        1 => 2,
                        2 => 3,
                        3 => 9,
                        _ => inp.u8(),
                    };
                    let comp = if inp.u8() & 1 == 0 {
                        COMP_ONBOARD
                    } else {
                        COMP_AUTOPILOT
                    };
                    let h = MavHeader {
                        system_id: u32::from(sys),
                        component_id: comp,
                        sequence: inp.u8(),
                    };
                    let msg = if k == 6 {
                        // A swarm status (core/src/gossip.rs): mostly well formed, with
                        // any floats, epochs, ages and occupants the input holds.
                        let f = |i: &mut Input| f32::from_le_bytes(i.u32().to_le_bytes());
                        let flags = inp.u8();
                        let st = crate::gossip::SwarmStatus {
                            started: flags & 1 == 1,
                            flying: true,
                            adrift: flags & 2 == 2,
                            arrived: flags & 8 == 8,
                            epoch: inp.u16(),
                            sigma: f(&mut inp),
                            speed: f(&mut inp),
                            scale: f(&mut inp),
                            ages_ds: inp.take(3).to_vec(),
                            occupant: inp.take(3).iter().map(|b| u16::from(b % 4)).collect(),
                            // Now and then a page, fitting or not.
                            page: (flags & 4 == 4).then(|| crate::gossip::Page {
                                n: 3,
                                ages_from: usize::from(flags >> 3 & 3),
                                occupant_from: usize::from(flags >> 5 & 3),
                                digest: u32::from(flags),
                            }),
                        };
                        let mut m = st.to_message();
                        if let MavMessage::V2_EXTENSION(d) = &mut m
                            && inp.u8() & 7 == 0
                        {
                            // Now and then a raw payload.
                            let raw = inp.take(249);
                            d.payload[..raw.len()].copy_from_slice(raw);
                        }
                        m
                    } else if k == 5 {
                        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                            custom_mode: inp.u32(),
                            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                            base_mode: MavModeFlag::empty(),
                            system_status: if inp.u8() & 1 == 0 {
                                MavState::MAV_STATE_ACTIVE
                            } else {
                                MavState::MAV_STATE_STANDBY
                            },
                            mavlink_version: 3,
                        })
                    } else {
                        // Near the origin most of the time, anything at all otherwise.
                        let wild = inp.u8() & 7 == 0;
                        let (dlat, dlon) = (inp.u16() as i16, inp.u16() as i16);
                        let (lat, lon, alt) = if wild {
                            (inp.u32() as i32, inp.u32() as i32, inp.u32() as i32)
                        } else {
                            let (lat, lon, alt) = agent
                                .context()
                                .mission
                                .origin
                                .to_mavlink_int([0.0, 0.0, -100.0]);
                            (lat + i32::from(dlat), lon + i32::from(dlon), alt)
                        };
                        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                            time_boot_ms: inp.u32(),
                            lat,
                            lon,
                            alt,
                            relative_alt: inp.u32() as i32,
                            vx: inp.u16() as i16,
                            vy: inp.u16() as i16,
                            vz: inp.u16() as i16,
                            hdg: inp.u16(),
                        })
                    };
                    let how = inp.u8();
                    if how & 1 == 1 {
                        signer.encode(h, &msg, ts, &mut buf);
                    } else {
                        proto::encode(h, &msg, &mut buf);
                    }
                    // Sometimes cut it, sometimes flip a bit.
                    if how & 6 == 2 {
                        let cut = usize::from(inp.u8()) % (buf.len() + 1);
                        buf.truncate(cut);
                    } else if how & 6 == 4 && !buf.is_empty() {
                        let at = usize::from(inp.u8()) % buf.len();
                        buf[at] ^= 1 << (inp.u8() % 8);
                    }
                }
            }
            // Kinds 1 and 4 come from the FC, the rest from peers.
            if kind % 7 == 1 || kind % 7 == 4 {
                fc_bytes(&mut fc_stats, &mut agent, &buf, now);
            } else {
                peer_datagram(&mut gate, &mut agent, &buf, now, ts);
            }
            if let TickResult::Setpoint(sp, o) = agent.tick(now) {
                out.setpoints += 1;
                assert!(
                    [sp.vx, sp.vy, sp.vz].iter().all(|v| v.is_finite()),
                    "setpoint not finite: {sp:?}"
                );
                assert!(o.vel_cmd.x.is_finite() && o.vel_cmd.y.is_finite(), "{o:?}");
            }
            // What peers report never drives the virtual leader beyond believable values.
            let law = agent.law_state();
            assert!(
                law.leader_speed.is_finite() && law.leader_speed <= 100.0,
                "leader speed {}",
                law.leader_speed
            );
            assert!(law.sigma.is_finite() && law.scale.is_finite(), "{law:?}");
            let v = agent.network_view(now);
            assert!(v.known <= 3 && v.usable_links <= 3, "{v:?}");
            let _ = agent.peer_position(now);
            let _ = agent.heartbeat(now);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fixed-seed ChaCha8 stream: the property test is the same on every run.
    struct Rng(rand_chacha::ChaCha8Rng);
    impl Rng {
        fn new(seed: u64) -> Self {
            use rand::SeedableRng;
            Self(rand_chacha::ChaCha8Rng::seed_from_u64(seed))
        }
        fn next(&mut self) -> u64 {
            rand::Rng::next_u64(&mut self.0)
        }
        fn bytes(&mut self, n: usize) -> Vec<u8> {
            (0..n).map(|_| self.next() as u8).collect()
        }
    }

    /// Inputs made of well-formed records (the layout `exercise` reads): own positions
    /// from the FC and peers' positions and heartbeats, with rising times, so that the
    /// path reaches the agent and the law; the mutations then break some of them.
    fn structured(rng: &mut Rng, records: usize) -> Vec<u8> {
        let mut v = vec![rng.next() as u8];
        let mut t_ms = 0u32;
        for _ in 0..records {
            let kind = [4u8, 4, 2, 3, 5, 6][(rng.next() % 6) as usize];
            let dt = 20 + (rng.next() % 40) as u8;
            t_ms += u32::from(dt);
            v.extend([kind, dt]);
            // Sender: our FC (sysid 2, component 1) or peer 1 or 3 (component 191).
            if kind == 4 {
                v.extend([1, 1]);
            } else {
                v.extend([[0u8, 2][(rng.next() % 2) as usize], 0]);
            }
            v.push(rng.next() as u8); // sequence
            if kind == 6 {
                v.push(1); // started
                v.extend(rng.bytes(2)); // epoch
                // sigma, speed, scale: plausible or anything.
                for _ in 0..3 {
                    let x = if rng.next().is_multiple_of(4) {
                        f32::from_bits(rng.next() as u32)
                    } else {
                        (rng.next() % 200) as f32 * 0.5
                    };
                    v.extend(x.to_le_bytes());
                }
                v.extend(rng.bytes(6)); // ages, occupants
                v.push(1); // not raw
            } else if kind == 5 {
                v.extend(rng.bytes(4));
                v.push(rng.next() as u8);
            } else {
                v.push(1); // near the origin
                v.extend(rng.bytes(4)); // lat/lon offsets
                v.extend(t_ms.to_le_bytes());
                v.extend(rng.bytes(4)); // relative_alt
                for _ in 0..3 {
                    v.extend(((rng.next() % 2000) as i16 - 1000).to_le_bytes());
                }
                v.extend(rng.bytes(2)); // hdg
            }
            v.push((rng.next() % 2) as u8); // signed or not, intact
        }
        v
    }

    #[test]
    fn ingest_survives_random_and_mutated_input() {
        // Bounded (a few seconds in the test profile) with a fixed seed; the cargo-fuzz
        // target `ingest` runs the same harness without a bound (docs/security.md).
        let mut rng = Rng::new(0x5eed_cafe_f00d_0001);
        let mut setpoints = 0;
        for i in 0..3000 {
            let len = 1 + (rng.next() % 512) as usize;
            let records = 1 + (rng.next() % 30) as usize;
            let mut input = if i % 3 == 0 {
                rng.bytes(len)
            } else {
                structured(&mut rng, records)
            };
            // Mutate: flip bits, overwrite a byte with a boundary value.
            for _ in 0..(rng.next() % 4) {
                let at = (rng.next() as usize) % input.len();
                input[at] = match rng.next() % 4 {
                    0 => 0xFD,
                    1 => 0xFF,
                    2 => 0,
                    _ => input[at] ^ (1 << (rng.next() % 8)),
                };
            }
            setpoints += exercise(&input).setpoints;
        }
        // The structured inputs do reach the law.
        assert!(setpoints > 1000, "{setpoints}");
    }

    #[test]
    fn ingest_regressions_replay() {
        // Inputs the fuzzer found (fuzz/regressions/ingest-*), replayed on every test run.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions");
        let Ok(entries) = std::fs::read_dir(&dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("ingest-"))
            {
                let data = std::fs::read(&p).unwrap();
                exercise(&data);
            }
        }
    }

    #[test]
    fn signed_peer_frames_pass_the_gate_and_others_are_counted() {
        use crate::proto::{COMP_ONBOARD, MavHeader, MavMessage};
        use crate::signing::{Signer, SigningKey};
        use mavlink::dialects::ardupilotmega::HEARTBEAT_DATA;
        let ts = 38_000_000_000_000;
        let key = || SigningKey::from_bytes([3; 32]);
        let mut gate = PeerGate::new(Some(Verifier::new(key(), ts)));
        let h = MavHeader {
            system_id: 1,
            component_id: COMP_ONBOARD,
            sequence: 0,
        };
        let m = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let mut dgram = Vec::new();
        proto::encode(h, &m, &mut dgram); // unsigned
        Signer::new(SigningKey::from_bytes([4; 32]), 0, 0).encode(h, &m, ts, &mut dgram);
        let mut good = Vec::new();
        Signer::new(key(), 0, 0).encode(h, &m, ts, &mut good);
        dgram.extend_from_slice(&good);
        dgram.extend_from_slice(&good); // replayed
        let mut n = 0;
        gate.admit(&dgram, ts, |_| n += 1);
        assert_eq!(n, 1);
        let st = gate.verifier.as_ref().unwrap().stats;
        assert_eq!(
            (st.verified, st.unsigned, st.bad_signature, st.replayed),
            (1, 1, 1, 1)
        );
        assert_eq!(gate.decode.frames, 4);
    }
}
