#!/usr/bin/env bash
# Daemon resource use (docs/performance.md): one `cmufc run` at a 50 Hz control rate beside
# `cmufc sitl` (PX4 personality, real time), with N simulated peers from
# examples/peer_load.rs (GLOBAL_POSITION_INT + HEARTBEAT at 10 Hz each, flying in formation
# with the daemon), optionally plus a GCS flood on the peer port. Per run it reports the
# daemon's CPU share over a measuring window (/proc/PID/stat, all threads), its peak RSS
# (VmHWM), its FC position -> setpoint latency p50/p99/max and its achieved formation
# setpoint rate (both from the daemon's exit report, src/latency.rs).
#
# Usage: scripts/bench-daemon.sh [-r REPEATS] [-w WARMUP_S] [-m WINDOW_S] [-o PORT_OFFSET]
#                                [-c "PEERS:GCS_RATE ..."] [-x WRAPPER]
#   default cases "5:0 100:0 100:2000": 5 peers, 100 peers, 100 peers + 2000 GCS frames/s;
#   -x runs the daemon under a wrapper, e.g. -x "chrt -f 50" (real-time priority, as root).
# CMUFC_BIN=path runs that daemon binary instead of this tree's (e.g. an older build, to
# compare; one without the control timing report shows only CPU and RSS).
# Everything stays on 127.0.0.1; every process it starts is stopped by its PID. To keep the
# ports away from anything else, run it in a network namespace of its own:
#   ip netns add perf; ip netns exec perf ip link set lo up
#   ip netns exec perf scripts/bench-daemon.sh
set -euo pipefail
cd "$(dirname "$0")/.."

repeats=3
warmup=25
window=30
offset=7100
cases="5:0 100:0 100:2000"
wrapper=""
while getopts "r:w:m:o:c:x:h" opt; do
  case $opt in
    r) repeats=$OPTARG ;;
    w) warmup=$OPTARG ;;
    m) window=$OPTARG ;;
    o) offset=$OPTARG ;;
    c) cases=$OPTARG ;;
    x) wrapper=$OPTARG ;;
    *) sed -n '2,19p' "$0"; exit 2 ;;
  esac
done

target=${CARGO_TARGET_DIR:-target}
cargo build --release --quiet --bin cmufc --example peer_load
cmufc=${CMUFC_BIN:-$target/release/cmufc}
load=$target/release/examples/peer_load
hz=$(getconf CLK_TCK)
work=$(mktemp -d /tmp/bench-daemon.XXXXXX)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap cleanup EXIT

fc_port=$((14540 + offset))
peer_port=$((15000 + offset))
listen_port=$((15900 + offset))
radio_port=$((14600 + offset))
gcs_port=$((14550 + offset))

# The SITL flies one vehicle (sysid 1); its peers are the load generator's.
cat >"$work/sitl.toml" <<EOF
name = "bench-daemon"
[swarm]
uavs = 1
spacing_m = 60
min_spacing_m = 20
altitude_m = 20
start = [0, 0]
target = [0, 3000]
[sim]
duration_s = 3600
EOF

config() { # peers -> the daemon's config on stdout
  local n=$1 vehicles
  vehicles=$(seq -s, 1 $((n + 1)))
  cat <<EOF
sysid = 1
[fc]
connection = "udpin:127.0.0.1:$fc_port"
auto_arm = true
[peers]
bind = "127.0.0.1:$peer_port"
send_to = ["127.0.0.1:$listen_port"]
[mission]
vehicles = [$vehicles]
shape = "wedge"
topology = "tree"
spacing_m = 60.0
min_spacing_m = 20.0
altitude_m = 20.0
start = [0.0, 0.0]
target = [0.0, 3000.0]
[mission.origin]
lat_deg = 47.397742
lon_deg = 8.545594
alt_m = 488.0
[[mission.interferers]]
north_m = 150.0
east_m = 900.0
power_dbm = 23.0
[[mission.interferers]]
north_m = -150.0
east_m = 1600.0
power_dbm = 26.0
[[mission.interferers]]
north_m = 0.0
east_m = 2400.0
power_dbm = 10.0
[rates]
control_hz = 50.0
peer_hz = 10.0
fc_position_hz = 50.0
[log]
dir = "$work/logs"
EOF
}

cpu_ticks() { # pid -> utime + stime of every thread, clock ticks
  awk '{ sub(/^.*\) /, ""); print $12 + $13 }' "/proc/$1/stat"
}

echo "daemon: $cmufc $("$cmufc" --version | cut -d' ' -f2-); wrapper: ${wrapper:-none}"
echo "machine: $(nproc) cores, $(lscpu | sed -n 's/^Model name: *//p'); load average $(cut -d' ' -f1-3 /proc/loadavg)"
printf '%-6s %-9s %-3s %8s %9s %8s %8s %8s %8s %9s %s\n' peers gcs_fps run cpu_% peak_rss p50_us p99_us max_us loop99us rate_hz notes
results=$work/results.txt
: >"$results"
for c in $cases; do
  peers=${c%%:*}
  gcs=${c##*:}
  for r in $(seq 1 "$repeats"); do
    dir=$work/run-$peers-$gcs-$r
    mkdir -p "$dir"
    config "$peers" >"$dir/vehicle-1.toml"
    pids=()
    "$cmufc" sitl "$work/sitl.toml" --speedup 1 --port-offset "$offset" \
      --radio-port "$radio_port" --gcs "127.0.0.1:$gcs_port" >"$dir/sitl.log" 2>&1 &
    pids+=($!)
    sleep 0.5
    "$load" --daemon "127.0.0.1:$peer_port" --listen "127.0.0.1:$listen_port" \
      --peers "$peers" --gcs-rate "$gcs" --duration-s $((warmup + window + 20)) \
      --altitude-m 20 >"$dir/load.log" 2>&1 &
    pids+=($!)
    # shellcheck disable=SC2086 # the wrapper is words
    $wrapper "$cmufc" run --config "$dir/vehicle-1.toml" >"$dir/daemon.log" 2>&1 &
    daemon=$!
    pids+=("$daemon")
    sleep "$warmup"
    t0=$(cpu_ticks "$daemon")
    sleep "$window"
    t1=$(cpu_ticks "$daemon")
    hwm=$(awk '/^VmHWM/ { print $2 " " $3 }' "/proc/$daemon/status")
    kill -TERM "$daemon"
    wait "$daemon" || true
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    cpu=$(awk -v a="$t0" -v b="$t1" -v hz="$hz" -v w="$window" 'BEGIN { printf "%.2f", 100 * (b - a) / hz / w }')
    timing=$( (grep -o 'control timing: .*' "$dir/daemon.log" || true) | tail -1 | sed 's/\x1b\[[0-9;]*m//g')
    arrival=$(sed -n 's/.*latency over [0-9]* ticks: \(p50 [^;]*\);.*/\1/p' <<<"$timing")
    in_loop=$(sed -n 's/.*in the control loop: \(p50 [^;]*\);.*/\1/p' <<<"$timing")
    p50=$(sed -n 's/^p50 \([0-9]*\) us.*/\1/p' <<<"$arrival")
    p99=$(sed -n 's/.* p99 \([0-9]*\) us.*/\1/p' <<<"$arrival")
    max=$(sed -n 's/.* max \([0-9]*\) us.*/\1/p' <<<"$arrival")
    loop99=$(sed -n 's/.* p99 \([0-9]*\) us.*/\1/p' <<<"$in_loop")
    rate=$(sed -n 's/.* setpoints at \([0-9.]*\) Hz.*/\1/p' <<<"$timing")
    watchdog=$(sed -n 's/.*; \([0-9]*\) watchdog ticks.*/\1/p' <<<"$timing")
    rss_mb=$(awk -v k="${hwm%% *}" 'BEGIN { printf "%.1f", k / 1024 }')
    printf '%-6s %-9s %-3s %8s %7sMB %8s %8s %8s %8s %9s %s\n' "$peers" "$gcs" "$r" "$cpu" "$rss_mb" \
      "${p50:--}" "${p99:--}" "${max:--}" "${loop99:--}" "${rate:--}" "watchdog ticks ${watchdog:--}"
    echo "$peers $gcs $cpu $rss_mb ${p50:-nan} ${p99:-nan} ${max:-nan} ${loop99:-nan} ${rate:-nan}" >>"$results"
  done
done

echo
echo "medians over $repeats runs (window ${window} s after ${warmup} s warm-up):"
printf '%-6s %-9s %8s %9s %8s %8s %8s %8s %9s\n' peers gcs_fps cpu_% peak_rss p50_us p99_us max_us loop99us rate_hz
for c in $cases; do
  peers=${c%%:*}
  gcs=${c##*:}
  line=""
  for col in 3 4 5 6 7 8 9; do
    m=$(awk -v p="$peers" -v g="$gcs" -v c="$col" '$1 == p && $2 == g { print $c }' "$results" |
      sort -g | awk '{ v[NR] = $1 } END { if (NR) print v[int((NR + 1) / 2)]; else print "-" }')
    line="$line $m"
  done
  read -r cpu rss p50 p99 max loop99 rate <<<"$line"
  printf '%-6s %-9s %8s %7sMB %8s %8s %8s %8s %9s\n' "$peers" "$gcs" "$cpu" "$rss" "$p50" "$p99" "$max" "$loop99" "$rate"
done
echo "logs: $work"
