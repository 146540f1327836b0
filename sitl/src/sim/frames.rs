//! The encoded MAVLink between the simulator's FCs, companions and radio: sequence
//! numbers, the frames into a companion (and its log), and the encoder.

use super::{FrameLog, LogLink};
use cmufc_core::companion::{Companion, Link};
use cmufc_core::proto::{self, COMP_AUTOPILOT, Frame, MavHeader, MavMessage};
use cmufc_core::signing::Verifier;
use cmufc_core::swarm_id::SwarmId;
use rayon::prelude::*;

/// One forged frame, heard by its target vehicle `j`: through its verifier (`Some` on a
/// signed network), into its log and its companion.
pub(super) fn forged_to(
    comp: &mut Companion,
    verifier: Option<&mut Verifier>,
    log: &mut dyn FrameLog,
    j: usize,
    t_us: u64,
    bytes: &[u8],
) {
    if let Some(v) = verifier
        && v.verify(bytes, super::signing_ts(t_us)).is_err()
    {
        return;
    }
    log.record(j, t_us, LogLink::PeerIn, bytes);
    if let Ok((fr, _)) = proto::decode(bytes) {
        let _ = comp.handle(t_us as f64 / 1e6, Link::Peers, &fr.header, &fr.msg);
    }
}

/// Sequence numbers of one companion's links (the daemon has one per link) and of its
/// FC.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Seqs {
    pub(super) fc: u8,
    pub(super) to_fc: u8,
    pub(super) to_peers: u8,
    pub(super) decisions: u8,
}

/// Logs the `BOOT` decision of a companion (re)started at `t_us`: a replay starts a fresh
/// companion there.
pub(super) fn log_boot(
    log: &mut dyn FrameLog,
    buf: &mut Vec<u8>,
    id: SwarmId,
    k: usize,
    t_us: u64,
) {
    let mut s = 0u8;
    let boot = cmufc_core::tlog::Decision::Boot.to_msg((t_us / 1000) as u32);
    encode_into(buf, id.sysid(), id.component(), &mut s, &boot);
    log.record(k, t_us, LogLink::Decision, buf);
}

/// One FC message to its companion, as bytes over the FC link (and into the log).
pub(super) fn fc_to_companion(
    c: &mut Companion,
    seq: &mut Seqs,
    log: &mut dyn FrameLog,
    buf: &mut Vec<u8>,
    k: usize,
    t_us: u64,
    msg: &MavMessage,
) {
    if let Some(f) = fc_frame(c.sysid(), seq, log, buf, k, t_us, msg) {
        let _ = c.handle(t_us as f64 / 1e6, Link::Fc, &f.header, &f.msg);
    }
}

/// One FC message to companion `k` (system `sysid`) as bytes over the FC link: logged,
/// and decoded as the companion will take it.
pub(super) fn fc_frame(
    sysid: u8,
    seq: &mut Seqs,
    log: &mut dyn FrameLog,
    buf: &mut Vec<u8>,
    k: usize,
    t_us: u64,
    msg: &MavMessage,
) -> Option<Frame> {
    encode_into(buf, sysid, COMP_AUTOPILOT, &mut seq.fc, msg);
    log.record(k, t_us, LogLink::FcIn, buf);
    proto::decode(buf).ok().map(|(f, _)| f)
}

/// The frames that reached companion k in a step's deliveries: `inbox[k]` holds the link
/// and the index in the step's decoded `frames` of each, in the order they reached it.
///
/// The deliveries (who hears what, with every random draw and log record) are decided
/// first, in slot order; then each companion handles its inbox. A companion's handling
/// changes nothing that the deliveries read, so this is the same as handling each frame
/// as it is delivered, and the companions can take theirs on all cores.
pub(super) type Inbox = Vec<(Link, usize)>;

/// Each companion handles its inbox (emptied) at time `t`, s; on all cores if `parallel`.
pub(super) fn handle_inboxes(
    comps: &mut [Companion],
    inbox: &mut [Inbox],
    frames: &[Frame],
    t: f64,
    parallel: bool,
) {
    let take = |(c, items): (&mut Companion, &mut Inbox)| {
        for (link, x) in items.drain(..) {
            let f = &frames[x];
            let _ = c.handle(t, link, &f.header, &f.msg);
        }
    };
    if parallel {
        comps
            .par_iter_mut()
            .zip(inbox.par_iter_mut())
            .for_each(take);
    } else {
        comps.iter_mut().zip(inbox.iter_mut()).for_each(take);
    }
}

/// Replaces `buf` with one MAVLink 2 frame of `msg` from (`sysid`, `comp`), and advances
/// that sender's sequence number.
pub(super) fn encode_into(buf: &mut Vec<u8>, sysid: u8, comp: u8, seq: &mut u8, msg: &MavMessage) {
    buf.clear();
    let h = MavHeader {
        system_id: u32::from(sysid),
        component_id: comp,
        sequence: *seq,
    };
    *seq = seq.wrapping_add(1);
    proto::encode(h, msg, buf);
}

/// The link report of vehicle `k`'s radio (`world::World::report`): its floor, and the
/// RSSI of each peer alive within range of both (`pos`, `rc`, `dead`, in slot order), from
/// (its system id, the radio's component) with sequence `seq` (advanced), encoded into
/// `buf`.
pub fn radio_report(
    r: &crate::scenario::Resolved,
    k: usize,
    (pos, rc, dead): (&[cmufc_core::geo::Ne], &[f64], &[bool]),
    rng: &mut rand_chacha::ChaCha8Rng,
    seq: &mut u8,
    buf: &mut Vec<u8>,
) -> (MavHeader, MavMessage) {
    let heard = (0..pos.len())
        .filter(|&j| j != k && !dead[j] && (pos[j] - pos[k]).norm() <= rc[k].min(rc[j]))
        .map(|j| (r.ids[j], pos[j]));
    let msg = r.world.report(pos[k], heard, rng).to_msg();
    let sysid = r.ids[k].sysid();
    encode_into(buf, sysid, cmufc_core::linkq::COMP_RADIO, seq, &msg);
    let h = MavHeader {
        system_id: u32::from(sysid),
        component_id: cmufc_core::linkq::COMP_RADIO,
        sequence: seq.wrapping_sub(1),
    };
    (h, msg)
}
