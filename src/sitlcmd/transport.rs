//! The SITL's transport: the impaired radio's queue, the links to the daemons and GCSs,
//! and the socket readers that feed the simulation loop.

use super::*;

/// A peer frame the impaired radio holds until `due` (simulated s); earliest first, then
/// in the order sent.
pub(super) struct InFlight {
    pub(super) due: f64,
    pub(super) seq: u64,
    pub(super) bytes: Vec<u8>,
    pub(super) to: SocketAddr,
}
impl PartialEq for InFlight {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == std::cmp::Ordering::Equal
    }
}
impl Eq for InFlight {}
impl PartialOrd for InFlight {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for InFlight {
    /// Reversed: `BinaryHeap` is a max-heap and the earliest frame must come out first.
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        o.due.total_cmp(&self.due).then(o.seq.cmp(&self.seq))
    }
}

/// The vehicles' outbound links: to each vehicle's daemon (UDP for PX4, TCP for
/// ArduPilot) and to the GCS.
///
/// Like PX4's and ArduPilot's MAVLink output on UDP, what one vehicle sends in one
/// simulation step goes out as one datagram (at most [`FC_DATAGRAM_MAX`] bytes), or one
/// write on TCP.
pub(super) struct VehicleLinks {
    pub(super) sysids: Vec<u8>,
    pub(super) seqs: Vec<u8>,
    pub(super) daemon_udp: Vec<Option<Arc<UdpSocket>>>,
    pub(super) daemon_remote: Vec<Option<SocketAddr>>,
    pub(super) tcp_tx: Vec<Option<mpsc::Sender<Vec<u8>>>>,
    pub(super) gcs: Vec<Arc<UdpSocket>>,
    pub(super) gcs_addr: SocketAddr,
    /// Per vehicle, the frames of this step not yet sent.
    pub(super) pending: Vec<Vec<u8>>,
    /// The FC link of each vehicle is down (fault): nothing goes to its daemon.
    pub(super) fc_down: Vec<bool>,
}

/// The largest datagram a vehicle's FC link carries, bytes (an Ethernet MTU less the IP
/// and UDP headers).
pub(super) const FC_DATAGRAM_MAX: usize = 1472;

impl VehicleLinks {
    /// Queues `msg` from vehicle `k`'s autopilot, to its daemon and to the GCS.
    pub(super) async fn send(&mut self, k: usize, msg: &MavMessage) {
        let h = MavHeader {
            system_id: u32::from(self.sysids[k]),
            component_id: COMP_AUTOPILOT,
            sequence: self.seqs[k],
        };
        self.seqs[k] = self.seqs[k].wrapping_add(1);
        let at = self.pending[k].len();
        proto::encode(h, msg, &mut self.pending[k]);
        if self.pending[k].len() > FC_DATAGRAM_MAX && at > 0 {
            let frame = self.pending[k].split_off(at);
            self.flush(k).await;
            self.pending[k] = frame;
        }
    }

    /// Sends vehicle `k`'s queued frames.
    pub(super) async fn flush(&mut self, k: usize) {
        if self.pending[k].is_empty() {
            return;
        }
        let b = &self.pending[k];
        if !self.fc_down[k] {
            if let (Some(s), Some(r)) = (&self.daemon_udp[k], self.daemon_remote[k]) {
                let _ = s.send_to(b, r).await;
            }
            if let Some(tx) = &self.tcp_tx[k] {
                let _ = tx.try_send(b.clone());
            }
        }
        let _ = self.gcs[k].send_to(b, self.gcs_addr).await;
        self.pending[k].clear();
    }

    /// Sends every vehicle's queued frames: once per simulation step.
    pub(super) async fn flush_all(&mut self) {
        for k in 0..self.pending.len() {
            self.flush(k).await;
        }
    }
}

pub(super) fn spawn_udp_reader(
    s: Arc<UdpSocket>,
    tx: mpsc::Sender<Inbound>,
    wrap: impl Fn(Vec<u8>, SocketAddr) -> Inbound + Send + 'static,
) {
    tokio::spawn(async move {
        let mut b = vec![0u8; 4096];
        loop {
            match s.recv_from(&mut b).await {
                Ok((len, from)) => {
                    if tx.send(wrap(b[..len].to_vec(), from)).await.is_err() {
                        return;
                    }
                }
                Err(_) => tokio::time::sleep(Duration::from_millis(1)).await,
            }
        }
    });
}

pub(super) fn spawn_tcp_server(
    l: TcpListener,
    k: usize,
    tx: mpsc::Sender<Inbound>,
    mut out: mpsc::Receiver<Vec<u8>>,
) {
    tokio::spawn(async move {
        loop {
            let Ok((stream, _)) = l.accept().await else {
                continue;
            };
            let _ = stream.set_nodelay(true);
            let (mut r, mut w) = stream.into_split();
            let tx2 = tx.clone();
            let reader = tokio::spawn(async move {
                let mut b = vec![0u8; 4096];
                loop {
                    match r.read(&mut b).await {
                        Ok(0) | Err(_) => return,
                        Ok(n) => {
                            if tx2
                                .send(Inbound::Vehicle(k, b[..n].to_vec(), Via::Daemon(None)))
                                .await
                                .is_err()
                            {
                                return;
                            }
                        }
                    }
                }
            });
            // Writes until the client goes away.
            loop {
                tokio::select! {
                    m = out.recv() => match m {
                        Some(bytes) => if w.write_all(&bytes).await.is_err() { break },
                        None => return,
                    },
                    _ = async { while !reader.is_finished() { tokio::time::sleep(Duration::from_millis(50)).await } } => break,
                }
            }
        }
    });
}
