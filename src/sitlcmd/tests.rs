use super::*;

fn addr(s: &str) -> SocketAddr {
    s.parse().unwrap()
}

#[test]
fn endpoints_follow_the_daemons_connection_strings() {
    // The scenario ports are the same rule: PX4 vehicle k sends from 14580+k to the
    // daemon's 14540+k, ArduPilot vehicle k serves TCP 5760+10k.
    let lo = std::net::Ipv4Addr::LOCALHOST.into();
    assert_eq!(
        Endpoint::for_connection(&fc_connection(AutopilotArg::Px4, lo, 2, 100)),
        Ok(Endpoint::Udp {
            bind: addr("127.0.0.1:14682"),
            to: Some(addr("127.0.0.1:14642")),
        })
    );
    assert_eq!(
        Endpoint::for_connection(&fc_connection(AutopilotArg::Ardupilot, lo, 2, 0)),
        Ok(Endpoint::Tcp {
            listen: addr("127.0.0.1:5780")
        })
    );
    // A daemon listening on every interface is reached on loopback; one that sends
    // (udpout) is answered from the address it sends to.
    assert_eq!(
        Endpoint::for_connection("udpin:0.0.0.0:14540"),
        Ok(Endpoint::Udp {
            bind: addr("127.0.0.1:14580"),
            to: Some(addr("127.0.0.1:14540")),
        })
    );
    assert_eq!(
        Endpoint::for_connection("udpout:127.0.0.1:14580"),
        Ok(Endpoint::Udp {
            bind: addr("127.0.0.1:14580"),
            to: None,
        })
    );
    for bad in [
        "serial:/dev/ttyAMA0:921600",
        "tcpin:0.0.0.0:5760",
        "udpbcast:192.168.1.255:14550",
    ] {
        let e = Endpoint::for_connection(bad).unwrap_err();
        assert!(e.contains("udpin, udpout and tcpout links only"), "{e}");
    }
    let e = Endpoint::for_connection("udpin:127.0.0.1:65500").unwrap_err();
    assert!(e.contains("above 65535"), "{e}");
}
