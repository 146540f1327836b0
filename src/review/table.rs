//! The metrics table printed and put in the report.

use super::*;
use cmufc_core::swarm_id::SwarmId;

/// One row of the metrics table: label, value, how it is measured.
pub(super) struct Row {
    pub(super) label: &'static str,
    pub(super) value: String,
    pub(super) how: String,
}

pub(super) fn opt(v: Option<f64>, unit: &str) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.2}{unit}"))
}

pub(super) fn table(rv: &Review) -> Vec<Row> {
    let s = &rv.summary;
    let m = &rv.mission;
    let row = |label, value: String, how: &str| Row {
        label,
        value,
        how: how.to_string(),
    };
    let l_min = m.law.l_min;
    let grid = format!("{GRID_HZ:.0} Hz review grid");
    vec![
        row("scenario", s.scenario.clone(), "the run folder's name"),
        row(
            "controller",
            s.controller.clone(),
            "from the mission in the sidecars",
        ),
        row(
            "seed",
            known(s.seed),
            "the sidecars' seed key (\"-\", null: the logs do not record it)",
        ),
        row("uavs", s.uavs.to_string(), "vehicle logs reviewed"),
        row(
            "flight time",
            format!("{:.2} s", s.sim_time_s),
            "last common grid step, from the earliest base_us",
        ),
        row(
            "review wall time",
            format!("{:.3} s", s.wall_time_s),
            "this review's own run time",
        ),
        row(
            "reached target",
            s.reached_target.to_string(),
            "\"target reached\" from every vehicle, or every UAV within arrival_radius_m of its last slot and below 1 m/s to the end",
        ),
        row(
            "time to target",
            opt(s.time_to_target_s, " s"),
            "the latest \"target reached\", or the first grid time from which the arrival condition holds",
        ),
        row(
            "min UAV distance",
            format!("{:.2} m", s.min_uav_distance_m),
            &format!("over the {grid}"),
        ),
        row(
            "min obstacle clearance",
            opt(s.min_obstacle_clearance_m, " m"),
            "to the obstacle edges",
        ),
        row(
            "UAV distance violations",
            s.uav_distance_violations.to_string(),
            &format!(
                "UAV pairs closer than l_min = {l_min} m, counted per grid step (not per physics step)"
            ),
        ),
        row(
            "obstacle violations",
            s.obstacle_clearance_violations.to_string(),
            &format!("UAV-obstacle pairs closer than l_min = {l_min} m to the edge, per grid step"),
        ),
        row(
            "connected fraction",
            format!("{:.4}", s.connected_fraction),
            "grid steps with a connected usable-link graph (d <= min(R_c,i, R_c,j))",
        ),
        row(
            "designed links usable",
            format!("{:.4}", s.designed_links_usable_fraction),
            "grid steps with every designed link usable",
        ),
        row(
            "min lambda_2",
            format!("{:.3}", s.min_lambda2),
            "of the usable-link graph",
        ),
        row(
            "max link / range",
            format!("{:.2}", s.max_designed_link_ratio),
            "largest designed link length / min(R_c,i, R_c,j)",
        ),
        row(
            "min formation scale",
            s.min_scale.map_or("-".into(), |x| format!("{x:.3}")),
            "smallest logged SCALE (or SLOT vector scale)",
        ),
        row(
            "formation RMS error",
            format!("{:.2} m", s.formation_rms_error_m),
            "position vs logged SLOT_N/SLOT_E, every tick",
        ),
        row(
            "repairs",
            s.repairs.to_string(),
            "EPOCH decisions whose announcement lists a refill, the most any vehicle logged",
        ),
        row(
            "reassignments",
            s.reassignments.to_string(),
            "EPOCH decisions in the logs, summed over vehicles",
        ),
        row(
            "repair disagreements",
            s.repair_disagreements.to_string(),
            "DISAGREE decisions in the logs, summed over vehicles",
        ),
        row(
            "mission fence",
            {
                let breaches: usize = (rv.vehicles.iter())
                    .map(|v| v.fence.iter().filter(|f| f.1).count())
                    .sum();
                let cuts: u64 = (rv.vehicles.iter())
                    .map(|v| {
                        v.ticks.iter().filter(|t| t.fence).count() as u64
                            + v.fence_cuts_outside_ticks
                    })
                    .sum();
                let closest = (rv.vehicles.iter())
                    .filter_map(|v| {
                        let f = cmufc_core::fence::Fence::new(
                            &v.side.companion.fence,
                            cmufc_core::fence::MissionShape {
                                route: &rv.ctx.route.points,
                                extent_m: rv.ctx.formation.radius(),
                                altitude_m: rv.mission.altitude_m,
                            },
                        )
                        .ok()??;
                        let d = (v.fixes.iter())
                            .map(|x| f.signed_distance(x.pos))
                            .fold(f64::INFINITY, f64::min);
                        Some((d, v.id))
                    })
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                let closest = match closest {
                    Some((d, id)) if d.is_finite() => {
                        format!("; closest to its edge {d:.1} m (vehicle {id})")
                    }
                    _ => "; no fence".into(),
                };
                format!("{breaches} breaches, {cuts} setpoints changed{closest}")
            },
            "FENCE 1 and FENCE_CUT decisions in the logs, summed over vehicles; the least horizontal distance of a logged position inside the edge of the vehicle's fence (negative: outside)",
        ),
        row(
            "attack alarms",
            {
                let mut ids: Vec<(SwarmId, SwarmId)> = (rv.vehicles.iter())
                    .flat_map(|v| v.id_alarms.iter().map(move |&a| (v.id, a)))
                    .collect();
                ids.sort_unstable();
                let holds: u64 = rv.vehicles.iter().map(|v| v.push_holds).sum();
                let named: Vec<String> = ids
                    .iter()
                    .map(|(v, a)| format!("vehicle {v} about {}", a.address()))
                    .collect();
                let named = if named.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", named.join(", "))
                };
                format!(
                    "{} identity alarms{named}, {holds} safety-push holds",
                    ids.len()
                )
            },
            "ID_ALARM and PUSH_HOLD 1 decisions in the logs: a system id heard as two vehicles or jumping about, and the safety layer pushing a vehicle beyond [law] safety_push_max_m (docs/security.md)",
        ),
        row(
            "braking assumed",
            {
                // Each vehicle's last figures; the least braking and the most lag of them.
                let last: Vec<(SwarmId, f64, f64)> = (rv.vehicles.iter())
                    .filter_map(|v| v.braking.last().map(|b| (v.id, b.1, b.2)))
                    .collect();
                match (
                    last.iter().map(|b| b.1).fold(f64::INFINITY, f64::min),
                    last.iter().map(|b| b.2).fold(f64::NEG_INFINITY, f64::max),
                ) {
                    (a, l) if a.is_finite() && l.is_finite() => format!(
                        "{a:.2} m/s², lag {l:.2} s at the end (least braking, most lag over {} vehicles)",
                        last.len()
                    ),
                    _ => "-".into(),
                }
            },
            "the last BRAKE and BRAKE_LAG decisions of each vehicle: the more conservative of [law], the FC's limits and what the vehicle was seen to do (docs/algorithm.md §3.21; \"-\": a log from before them)",
        ),
        row(
            "rejected inputs",
            known(s.rejected_inputs),
            "the last logged RJ_* counters of each daemon run without RJ_OWNID (our own echo), summed (\"-\": none logged)",
        ),
        row(
            "route length",
            format!("{:.1} m", s.route_length_m),
            "the leader's route, re-planned from the mission",
        ),
        row(
            "radio frames",
            format!(
                "{} sent, {} delivered",
                s.radio_frames_sent, s.radio_frames_delivered
            ),
            "peer GLOBAL_POSITION_INT and HEARTBEAT frames sent x receivers, and received",
        ),
        row(
            "events",
            rv.events.len().to_string(),
            "status texts, escapes, safety-layer activations, readiness",
        ),
    ]
}

pub(super) fn print_table(rows: &[Row]) {
    let w = rows.iter().map(|r| r.label.len()).max().unwrap_or(0);
    for r in rows {
        println!("  {:<w$}  {}", r.label, r.value);
    }
}
