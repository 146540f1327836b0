//! Formations of more than one bank of system ids (`swarm_id`): one system id, several
//! vehicles, told apart by their companions' components.

use super::*;
use crate::swarm_id::SwarmId;

/// Bank 1's system id 2.
const B1_2: u16 = 256 + 2;

fn header(system_id: u32, component_id: u8) -> MavHeader {
    MavHeader {
        system_id,
        component_id,
        sequence: 0,
    }
}

/// Agent `own` of a V of three: sysid 2 of bank 0, sysid 2 of bank 1, sysid 3 of bank 0.
fn agent_of(own: u16) -> Agent {
    let id = |v: u16| SwarmId::try_from(v).unwrap();
    let slots = vec![id(2), id(B1_2), id(3)];
    Agent::new(open_v(3, 40.0, 500.0), AgentConfig::new(id(own), slots)).unwrap()
}

#[test]
fn two_vehicles_with_one_system_id_are_two_members() {
    // Given vehicle 2 of bank 0, with a fresh own state.
    let mut a = agent_of(2);
    a.handle_fc(0.0, &fc(), &gpi_at(&a, 5.0, 5.0, 100));
    // Bank 1's vehicle 2 (component 194) is the member in slot 1, not us.
    let m = gpi_at(&a, 40.0, 0.0, 200);
    assert_eq!(a.accept_peer(0.01, &header(2, 194), &m), Ok(()));
    assert!(a.peer_view(1, 0.01).is_some());
    assert_eq!(a.peer_slot(&header(2, 194)), Some(1));
    // Our own address is still ours, and bank 2 has no member here.
    let m = gpi_at(&a, 900.0, 0.0, 300);
    assert_eq!(
        a.accept_peer(0.02, &header(2, COMP_ONBOARD), &m),
        Err(Reject::SpoofedOwnId)
    );
    assert_eq!(
        a.accept_peer(0.02, &header(2, 195), &m),
        Err(Reject::UnknownPeer)
    );
    // Nor is a component that no companion sends from a member.
    assert_eq!(
        a.accept_peer(0.02, &header(3, 190), &m),
        Err(Reject::UnknownPeer)
    );
}

#[test]
fn a_vehicle_of_bank_1_flies_on_its_fc_s_plain_system_id() {
    // Vehicle 258's FC is system 2, component 1, on its own link.
    let mut a = agent_of(B1_2);
    assert_eq!(a.sysid(), 2);
    a.handle_fc(0.0, &fc(), &gpi_at(&a, 40.0, 0.0, 100));
    assert!(a.own_state().is_some());
    // Bank 0's vehicle 2 is a peer (slot 0), not an echo of us.
    let m = gpi_at(&a, 0.0, 0.0, 200);
    assert_eq!(a.accept_peer(0.01, &header(2, COMP_ONBOARD), &m), Ok(()));
    assert!(a.peer_view(0, 0.01).is_some());
}

#[test]
fn a_forwarded_fc_names_a_member_only_in_a_formation_of_one_bank() {
    // An FC carries only its system id: across banks it could be either vehicle 3.
    let mut a = agent_of(2);
    let m = gpi_at(&a, 80.0, 0.0, 200);
    assert_eq!(
        a.accept_peer(0.01, &header(3, COMP_AUTOPILOT), &m),
        Err(Reject::UnknownPeer)
    );
    // In one bank (1, 2, 3) it is vehicle 3's.
    let mut one = agent();
    let m = gpi_at(&one, 80.0, 0.0, 200);
    assert_eq!(
        one.accept_peer(0.01, &header(3, COMP_AUTOPILOT), &m),
        Ok(())
    );
}
