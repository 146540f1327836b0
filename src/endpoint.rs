//! The SITL's side of one vehicle's FC link: where the UDP SITL serves a vehicle, derived
//! from the daemon's `fc.connection` string. Plain data, shared by `cmufc sitl`
//! ([`crate::sitlcmd`]) and the formation's configs ([`crate::fleet`]).

use std::net::SocketAddr;

/// UDP port of a SITL vehicle, above the daemon's `udpin` port (PX4 SITL: 14580 for 14540).
pub const UDPIN_VEHICLE_PORT_ABOVE: u16 = 40;

/// The SITL's side of one vehicle's FC link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    /// A UDP socket bound at `bind` that sends to `to` (the daemon's `udpin` address), or
    /// to whoever sent to it last when None (the daemon's `udpout`).
    Udp {
        /// The vehicle's own address.
        bind: SocketAddr,
        /// The daemon's address, if fixed.
        to: Option<SocketAddr>,
    },
    /// A TCP server at `listen` (the daemon's `tcpout`).
    Tcp {
        /// The vehicle's own address.
        listen: SocketAddr,
    },
}

impl Endpoint {
    /// The SITL side of the daemon's connection string `c`: `udpin:A:P` is a vehicle that
    /// sends from port P + [`UDPIN_VEHICLE_PORT_ABOVE`] to A:P (127.0.0.1 for 0.0.0.0),
    /// `udpout:A:P` one bound at A:P, `tcpout:A:P` one listening at A:P. A serial port or
    /// any other link cannot be simulated.
    pub fn for_connection(c: &str) -> Result<Self, String> {
        let (proto, rest) = c.split_once(':').unwrap_or((c, ""));
        let addr = || {
            rest.parse::<SocketAddr>()
                .map_err(|_| format!("{c:?}: expected {proto}:<ip address>:<port>"))
        };
        match proto {
            "udpin" => {
                let mut to = addr()?;
                if to.ip().is_unspecified() {
                    to.set_ip(match to {
                        SocketAddr::V4(_) => std::net::Ipv4Addr::LOCALHOST.into(),
                        SocketAddr::V6(_) => std::net::Ipv6Addr::LOCALHOST.into(),
                    });
                }
                let port = to
                    .port()
                    .checked_add(UDPIN_VEHICLE_PORT_ABOVE)
                    .ok_or_else(|| {
                        format!("{c:?}: the SITL vehicle would send from a port above 65535")
                    })?;
                Ok(Self::Udp {
                    bind: SocketAddr::new(to.ip(), port),
                    to: Some(to),
                })
            }
            "udpout" => Ok(Self::Udp {
                bind: addr()?,
                to: None,
            }),
            "tcpout" => Ok(Self::Tcp { listen: addr()? }),
            _ => Err(format!(
                "{c:?}: the SITL serves udpin, udpout and tcpout links only; a SITL copy of a field config uses e.g. \"udpin:127.0.0.1:14540\""
            )),
        }
    }

    /// The address the SITL binds for this vehicle.
    pub fn sitl_addr(&self) -> SocketAddr {
        match *self {
            Self::Udp { bind, .. } => bind,
            Self::Tcp { listen } => listen,
        }
    }
}
