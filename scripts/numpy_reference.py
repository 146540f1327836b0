#!/usr/bin/env python3
"""numpy reference for the speed figures of `cargo bench --bench scale`.

This is a yardstick, not a second implementation of the product. It is a plain, vectorised
numpy model of the per-step arithmetic of a consensus formation with a speed-based
artificial potential field (SAPF), flown at the Rust simulator's rates, so that the Rust
"x real time" figures can be set beside what dense numpy does with the same N. It has no
MAVLink, no radio frames, no gossip, no repair, no safety layer, no logs and no per-vehicle
agents: one set of N x N arrays stands for the whole formation. The method is described in
docs/performance.md, "The numpy reference".

Per control step (20 Hz), for all N vehicles at once:
  1. pairwise distances, N x N;
  2. R_c per vehicle (Eq. 10, consistent form, docs/algorithm.md §3.2): noise plus the
     interference of K = 2 fixed ground sources (Eq. 5-9); adjacency d_ij <= min(R_c,i, R_c,j);
  3. the formation scale s (longest designed link under scale_margin * R_c) and the consensus
     velocity command around a virtual leader;
  4. SAPF repulsion from the other vehicles (N x N) and from M = 10 obstacles (N x M), with the
     speed-steering term for obstacles;
  5. saturation at v_max.
Per physics step (40 Hz): first-order velocity tracking under an acceleration limit, then
p += v dt.

Output: one line per size on stdout, `numpy <shape> <N> <sim_s> <x_real_time> <ms_per_sim_s>`.
Frames and units: horizontal NE, metres, m/s, m/s^2, seconds; the leader flies north.
"""

import argparse
import math
import os
import sys
import time

# One thread, as `sim::run` is single-threaded. Must be set before numpy loads OpenBLAS.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

try:
    import numpy as np
except ImportError:
    print("numpy_reference.py: numpy is not installed for this Python", file=sys.stderr)
    sys.exit(3)

# Rates: the Rust simulator's defaults (`[sim] physics_dt_s = 0.025`, `control_hz = 20`).
PHYSICS_HZ = 40.0  # Hz
CONTROL_HZ = 20.0  # Hz

# Channel of the scale bench world (config/scenarios/scale-*.toml, docs/algorithm.md §3.1).
C_LIGHT = 299_792_458.0  # m/s
CARRIER_HZ = 2.4e9  # Hz
UAV_POWER_DBM = -4.0  # dBm, transmit power (0 dBi antennas, no extra loss)
NOISE_DBM = -100.0  # dBm, sigma^2
SINR_TH_DB = 10.0  # dB
ALPHA_UAV = 2.0  # path-loss exponent, UAV-UAV (free space)
ALPHA_GROUND = 2.0  # path-loss exponent, ground source to UAV
LOS_A, LOS_B = 9.61, 0.16  # Eq. 6, urban, theta in degrees
NLOS_KAPPA = 0.2  # Eq. 5, NLoS attenuation
ALTITUDE_M = 100.0  # m above the ground sources

# K = 2 fixed ground interferers, far from the route: [north m, east m], power dBm.
# They lower R_c by under 1 % (198.3 m to about 197 m); the work is what matters here.
INTERFERERS_NE = np.array([[2000.0, -4000.0], [3500.0, 4500.0]])  # m
INTERFERERS_DBM = np.array([-3.0, 0.0])  # dBm

# Formation and law.
SPACING_M = 40.0  # m, designed neighbour link at scale 1
SCALE_MARGIN = 0.8  # links must fit under 0.8 * min(R_c,a, R_c,b) (Rust `scale_margin`)
K_P = 0.5  # 1/s, pull toward the own slot
K_C = 0.2  # 1/s, consensus gain per in-range neighbour
LEADER_SPEED = 5.0  # m/s, leader cruise, north
LEADER_ACCEL = 1.0  # m/s^2, leader speed ramp
V_MAX = 10.0  # m/s, command saturation and airframe limit
A_MAX = 3.0  # m/s^2, airframe acceleration limit
TAU_S = 0.3  # s, velocity response lag (Rust `response_lag_s`)

# SAPF. Repulsion is a velocity term here, v_rep * ((r_inf - l) / (r_inf - l_min))^2 inside
# the influence radius, growing as l falls toward l_min and beyond.
L_MIN = 20.0  # m, safe distance
UAV_INFLUENCE_M = 60.0  # m, centre-to-centre distance at which UAV-UAV repulsion starts
OBS_INFLUENCE_M = 60.0  # m from an obstacle's edge
V_REP = 2.0  # m/s, repulsion at l = l_min
K_STEER = 0.3  # speed-steering gain (dimensionless: fraction of |v| at l = l_min)
L_FLOOR = 0.5  # m, floor on distances so the field stays finite
M_OBSTACLES = 10


def dbm_to_mw(dbm):
    return 10.0 ** (dbm / 10.0)


# Eq. 10 (consistent form): R_c = lambda/(4 pi) * (P / (SINR_th (sigma^2 + I)))^(1/alpha).
LAMBDA_M = C_LIGHT / CARRIER_HZ  # m
BETA0 = (LAMBDA_M / (4.0 * math.pi)) ** 2  # free-space gain at 1 m
RC_COEFF = (LAMBDA_M / (4.0 * math.pi)) * (
    dbm_to_mw(UAV_POWER_DBM) / 10.0 ** (SINR_TH_DB / 10.0)
) ** (1.0 / ALPHA_UAV)  # m * mW^(1/alpha)
NOISE_MW = dbm_to_mw(NOISE_DBM)  # mW
RC_NOISE_ONLY_M = RC_COEFF * NOISE_MW ** (-1.0 / ALPHA_UAV)  # m, about 198


def v_position(k, length):
    """Slot k of a V (0 apex, then left 1, right 1, left 2, ...), formation frame [x fwd, y right], m."""
    m = (k + 1) // 2
    side = np.where(k % 2 == 1, -1.0, 1.0)
    c = math.cos(math.pi / 4.0)
    return np.stack([-m * length * c, side * m * length * c], axis=-1)


def formation(shape, n):
    """Slot offsets at scale 1 (N x 2, m; x north, y east as the leader flies north) and the
    designed links, a tree (index arrays a, b)."""
    k = np.arange(n)
    if shape == "line":
        off = np.stack([np.zeros(n), (k - (n - 1) / 2.0) * SPACING_M], axis=-1)
        a, b = k[1:] - 1, k[1:]
    elif shape == "grid":
        cols = math.ceil(math.sqrt(n))
        row, col = k // cols, k % cols
        off = np.stack([-row * SPACING_M, (col - (cols - 1) / 2.0) * SPACING_M], axis=-1)
        # Front row linked along the row, every other slot to the slot ahead of it.
        front = k[(row == 0) & (col > 0)]
        rest = k[row > 0]
        a = np.concatenate([front - 1, rest - cols])
        b = np.concatenate([front, rest])
    elif shape == "nestedv":
        group, member = k // 5, k % 5
        off = v_position(group, 3.0 * SPACING_M) + v_position(member, SPACING_M)
        # Within a group, member m to m - 2 (1 and 2 to the apex); apexes likewise.
        inner = k[member > 0]
        inner_to = inner - np.where(member[inner] <= 2, member[inner], 2)
        apex = k[(member == 0) & (group > 0)]
        apex_to = apex - 5 * np.where(group[apex] <= 2, group[apex], 2)
        a = np.concatenate([inner_to, apex_to])
        b = np.concatenate([inner, apex])
    else:
        raise ValueError(shape)
    off = off - off.mean(axis=0) * [0.0, 1.0]  # centred across the track
    return off.astype(float), a, b


def obstacles(off):
    """M circles along the route (north), alternately left and right of the formation's
    path, edge 25 m outside its widest slot: centres M x 2 (m), radii M (m)."""
    half_width = np.abs(off[:, 1]).max()
    j = np.arange(M_OBSTACLES)
    radius = 10.0 + 2.0 * (j % 5)  # m
    north = 50.0 + 60.0 * j  # m
    east = np.where(j % 2 == 0, 1.0, -1.0) * (half_width + 25.0 + radius)
    return np.stack([north, east], axis=-1), radius


class Model:
    """The whole formation as arrays: positions and velocities N x 2 (m, m/s)."""

    def __init__(self, shape, n):
        self.off, self.link_a, self.link_b = formation(shape, n)
        self.link_len = np.linalg.norm(self.off[self.link_a] - self.off[self.link_b], axis=1)
        self.obs_c, self.obs_r = obstacles(self.off)
        self.int_mw = dbm_to_mw(INTERFERERS_DBM)  # mW
        self.leader_p = np.zeros(2)  # m
        self.leader_speed = 0.0  # m/s
        self.pos = self.leader_p + self.off  # m, every vehicle starts in its slot
        self.vel = np.zeros((n, 2))  # m/s
        self.cmd = np.zeros((n, 2))  # m/s, last velocity command
        self.scale = 1.0
        self.n_links = 0  # in-range pairs at the last control step (for --check)

    def copy(self):
        m = Model.__new__(Model)
        m.__dict__.update({k: (v.copy() if isinstance(v, np.ndarray) else v)
                           for k, v in self.__dict__.items()})
        return m

    def comm_range(self):
        """Eq. 5-10: R_c per vehicle, m (N), from noise plus the K interferers."""
        dh = self.pos[:, None, :] - INTERFERERS_NE[None, :, :]  # N x K x 2, m
        d2 = np.maximum((dh * dh).sum(axis=2) + ALTITUDE_M**2, 1.0)  # m^2
        d = np.sqrt(d2)  # m
        theta = np.degrees(np.arcsin(np.clip(ALTITUDE_M / d, -1.0, 1.0)))  # Eq. 7, degrees
        p_los = 1.0 / (1.0 + LOS_A * np.exp(-LOS_B * (theta - LOS_A)))  # Eq. 6
        path = d ** (-ALPHA_GROUND)  # 1/m^alpha
        i_mw = (self.int_mw * BETA0 * path * (p_los + (1.0 - p_los) * NLOS_KAPPA)).sum(axis=1)  # Eq. 5, 9
        return RC_COEFF * (NOISE_MW + i_mw) ** (-1.0 / ALPHA_UAV)  # Eq. 10, m

    def control_step(self, dt):
        p, v = self.pos, self.vel
        # Virtual leader: north, speed ramped to LEADER_SPEED.
        self.leader_speed = min(LEADER_SPEED, self.leader_speed + LEADER_ACCEL * dt)
        v_lead = np.array([self.leader_speed, 0.0])  # m/s
        self.leader_p = self.leader_p + v_lead * dt

        # 1. Pairwise distances, N x N. diff[i, j] = p_j - p_i (m).
        diff = p[None, :, :] - p[:, None, :]
        d = np.sqrt((diff * diff).sum(axis=2))  # m
        np.fill_diagonal(d, np.inf)

        # 2. R_c per vehicle and adjacency d_ij <= min(R_c,i, R_c,j).
        rc = self.comm_range()  # m
        adj = d <= np.minimum(rc[:, None], rc[None, :])
        self.n_links = int(adj.sum()) // 2

        # 3. Scale: the largest s <= 1 with every designed link under margin * min R_c.
        rc_link = np.minimum(rc[self.link_a], rc[self.link_b])
        fit = (SCALE_MARGIN * rc_link / self.link_len).min() if self.link_len.size else 1.0
        self.scale = float(min(1.0, max(fit, 1e-3)))
        rel = self.scale * self.off  # slots relative to the leader, m
        # Consensus: sum_j A_ij ((p_j - slot_j) - (p_i - slot_i)) = A e - deg e.
        a = adj.astype(float)
        e = p - rel  # m
        consensus = a @ e - a.sum(axis=1)[:, None] * e  # m
        cmd = v_lead + K_P * (self.leader_p + rel - p) + K_C * consensus  # m/s

        # 4a. SAPF, UAV-UAV: away from every vehicle closer than UAV_INFLUENCE_M.
        l = np.maximum(d, L_FLOOR)
        w = V_REP * (np.clip(UAV_INFLUENCE_M - l, 0.0, None) / (UAV_INFLUENCE_M - L_MIN)) ** 2  # m/s
        w = w / l  # 1/s, so that w_ij * diff_ij has magnitude in m/s
        # sum_j w_ij (p_i - p_j) = rowsum(w) p_i - w p
        cmd += w.sum(axis=1)[:, None] * p - w @ p

        # 4b. SAPF, obstacles (N x M): edge repulsion plus the speed-steering term.
        dc = p[:, None, :] - self.obs_c[None, :, :]  # N x M x 2, m
        dist = np.maximum(np.sqrt((dc * dc).sum(axis=2)), 1e-9)  # m
        out = dc / dist[:, :, None]  # outward unit vectors
        edge = np.maximum(dist - self.obs_r[None, :], L_FLOOR)  # m
        g = (np.clip(OBS_INFLUENCE_M - edge, 0.0, None) / (OBS_INFLUENCE_M - L_MIN)) ** 2  # 0..
        cmd += V_REP * (g[:, :, None] * out).sum(axis=1)  # m/s
        speed = np.sqrt((v * v).sum(axis=1))  # m/s
        vhat = v / np.maximum(speed, 1e-9)[:, None]
        cos_phi = -(out * vhat[:, None, :]).sum(axis=2)  # cos of the angle between v and the obstacle
        side = out + cos_phi[:, :, None] * vhat[:, None, :]  # outward, less its part along v
        side /= np.maximum(np.sqrt((side * side).sum(axis=2)), 1e-9)[:, :, None]
        steer = K_STEER * g * speed[:, None] * np.clip(cos_phi, 0.0, None)  # m/s
        cmd += (steer[:, :, None] * side).sum(axis=1)

        # 5. Saturate at v_max.
        cn = np.sqrt((cmd * cmd).sum(axis=1))
        self.cmd = cmd * np.minimum(1.0, V_MAX / np.maximum(cn, 1e-9))[:, None]

    def physics_step(self, dt):
        acc = (self.cmd - self.vel) / max(TAU_S, dt)  # m/s^2, first-order lag
        an = np.sqrt((acc * acc).sum(axis=1))
        acc *= np.minimum(1.0, A_MAX / np.maximum(an, 1e-9))[:, None]
        self.vel += acc * dt
        vn = np.sqrt((self.vel * self.vel).sum(axis=1))
        self.vel *= np.minimum(1.0, V_MAX / np.maximum(vn, 1e-9))[:, None]
        self.pos += self.vel * dt


def fly(model, control_steps, per_control):
    dt_c, dt_p = 1.0 / CONTROL_HZ, 1.0 / PHYSICS_HZ
    for _ in range(control_steps):
        model.control_step(dt_c)
        for _ in range(per_control):
            model.physics_step(dt_p)


def measure(shape, n, sim_s, budget_s, min_sim_s, check):
    per_control = round(PHYSICS_HZ / CONTROL_HZ)
    model = Model(shape, n)
    model.control_step(1.0 / CONTROL_HZ)  # warm-up, untimed
    # Probe 0.5 s of sim time on a copy to decide how much to run within the budget.
    probe = model.copy()
    t0 = time.perf_counter()
    fly(probe, 10, per_control)
    cost = (time.perf_counter() - t0) / (10 / CONTROL_HZ)  # wall s per sim s
    run_s = sim_s
    if cost * sim_s > budget_s:
        run_s = max(min(min_sim_s, sim_s), math.floor(budget_s / cost))
    steps = max(1, round(run_s * CONTROL_HZ))
    run_s = steps / CONTROL_HZ
    t0 = time.perf_counter()
    fly(model, steps, per_control)
    wall = time.perf_counter() - t0
    if check:
        e = model.pos - (model.leader_p + model.scale * model.off)
        dmin = math.inf
        if n > 1:
            diff = model.pos[None, :, :] - model.pos[:, None, :]
            dd = np.sqrt((diff * diff).sum(axis=2))
            np.fill_diagonal(dd, np.inf)
            dmin = dd.min()
        clear = (np.linalg.norm(model.pos[:, None, :] - model.obs_c[None], axis=2) - model.obs_r).min()
        print(f"check {shape} {n}: R_c {model.comm_range().min():.1f}-{model.comm_range().max():.1f} m "
              f"(noise only {RC_NOISE_ONLY_M:.1f} m), scale {model.scale:.3f}, in-range pairs {model.n_links}, "
              f"leader north {model.leader_p[0]:.1f} m, max slot error {np.abs(e).max():.2f} m, "
              f"min UAV distance {dmin:.1f} m, min obstacle clearance {clear:.1f} m, "
              f"max speed {np.linalg.norm(model.vel, axis=1).max():.2f} m/s", file=sys.stderr)
    return run_s, wall


def sizes_arg(text):
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of integers: {text!r}")
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"sizes must be integers >= 1: {text!r}")
    return sizes


def positive(text):
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}")
    if not (x > 0.0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return x


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=sizes_arg, default=[5, 30, 100, 250, 1000],
                    help="comma-separated N (default 5,30,100,250,1000)")
    ap.add_argument("--sim-s", type=positive, default=60.0, help="simulated seconds per size (default 60)")
    ap.add_argument("--shape", choices=["line", "grid", "nestedv"], default="grid")
    ap.add_argument("--budget-s", type=positive, default=25.0,
                    help="wall seconds per size; above it fewer sim seconds are run (default 25)")
    ap.add_argument("--min-sim-s", type=positive, default=5.0,
                    help="never fewer simulated seconds than this (default 5)")
    ap.add_argument("--check", action="store_true", help="print the final state's sanity figures to stderr")
    args = ap.parse_args()
    for n in args.sizes:
        run_s, wall = measure(args.shape, n, args.sim_s, args.budget_s, args.min_sim_s, args.check)
        print(f"numpy {args.shape} {n} {run_s:g} {run_s / wall:.2f} {1000.0 * wall / run_s:.2f}", flush=True)


if __name__ == "__main__":
    main()
