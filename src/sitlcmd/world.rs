//! The world `cmufc sitl` serves: from a scenario, or from a folder of daemon configs
//! (`crate::fleet`), with where each vehicle, the radio hub and the link reports are.

use super::*;

/// What the SITL serves: the world, and where each vehicle and the radio hub listen.
pub(super) struct World {
    /// Name, airframe ([vehicle]) and [sim] settings.
    pub(super) sc: Scenario,
    /// The layout: mission, start positions, system ids (slot order).
    pub(super) resolved: Resolved,
    /// Seed of the layout (scenario) and of the radio's losses.
    pub(super) seed: u64,
    /// Each vehicle's FC link, in slot order.
    pub(super) endpoints: Vec<Endpoint>,
    /// The peer radio hub.
    pub(super) hub: SocketAddr,
    /// Where each vehicle's radio reports go, in slot order.
    pub(super) reports: Vec<Option<SocketAddr>>,
}

pub(super) fn world(a: &SitlArgs) -> anyhow::Result<World> {
    if let Some(dir) = &a.configs {
        let f = crate::fleet::Fleet::load(dir)?;
        let seed = a.seed.unwrap_or(0);
        return Ok(World {
            sc: f.scenario(a.duration_s),
            resolved: f.resolved(seed),
            seed,
            endpoints: f.endpoints.clone(),
            hub: f.hub,
            reports: f.reports.clone(),
        });
    }
    let path = a
        .scenario
        .as_ref()
        .context("give a scenario file or --configs DIR")?;
    let mut sc = Scenario::load(path)?;
    if let Some(k) = a.interference {
        sc.sim.interference = k.into();
    }
    anyhow::ensure!(
        !cmufc_sitl::faults::Faults(sc.faults.clone()).any_spoof(),
        "{}: `spoof` faults run in the lockstep simulator (`cmufc sim`); against real daemons, \
         send the forged frames yourself (docs/security.md, the attack suite)",
        path.display()
    );
    // Keys of the lockstep simulator's radio, which the UDP SITL does not have.
    if sc.sim.signing {
        tracing::warn!(
            "{}: [sim] signing signs the lockstep simulator's radio only; here the daemons sign \
             their own peer links (`cmufc launch --sign`, [signing] in their configs)",
            path.display()
        );
    }
    if sc.sim.forward_fc {
        tracing::warn!(
            "{}: [sim] forward_fc is the lockstep simulator's; here forward the FC positions \
             with a router on each companion board (docs/deploy.md §7)",
            path.display()
        );
    }
    let seed = a.seed.unwrap_or(sc.seed);
    let resolved = sc.resolve(seed, Controller::Cmufc, path)?;
    let endpoints = (0..resolved.mission.uavs)
        .map(|k| Endpoint::for_connection(&fc_connection(a.autopilot, a.bind, k, a.port_offset)))
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("--port-offset {}: {e}", a.port_offset))?;
    let reports = (0..resolved.mission.uavs)
        .map(|k| {
            let Some(base) = a.report_port else {
                return Ok(None);
            };
            u16::try_from(k)
                .ok()
                .and_then(|k| base.checked_add(k))
                .map(|p| Some(SocketAddr::new(a.bind, p)))
                .with_context(|| format!("--report-port {base}: vehicle {k}'s is above 65535"))
        })
        .collect::<anyhow::Result<_>>()?;
    Ok(World {
        sc,
        resolved,
        seed,
        endpoints,
        hub: SocketAddr::new(a.bind, a.radio_port),
        reports,
    })
}
