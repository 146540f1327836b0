//! Scale (issues 7 and 16): simulation speed (simulated seconds per wall second, `sim::run`
//! as `wall_time_s`: planning and the lockstep loop with every FC, setpoint and peer frame
//! encoded and decoded as MAVLink 2, no logs) for N = 5 ... 1000 vehicles in line, grid and
//! nested V formations, with the world of `config/scenarios/scale-*.toml` (R_c about 200 m);
//! then, in the same sitting, the numpy reference (`scripts/numpy_reference.py`,
//! docs/performance.md) at the same sizes, when a Python with numpy is found
//! (`CMUFC_PYTHON`, else `python3`).
//!
//! Run: `cargo bench --bench scale` (prints a table of medians; not a pass/fail test).
//! `CMUFC_BENCH_RUNS` sets the runs per cell (default 3), `CMUFC_BENCH_SIM_S` the simulated
//! time per run (default 60 s), `CMUFC_BENCH_SIZES` the sizes (default 5,30,100,250,1000),
//! `CMUFC_BENCH_PLOT` a PNG to draw the table into (docs/scale.png is made so). Each row
//! also gives the peer radio's load per vehicle (`radio_load`: bytes and frames a vehicle
//! sends per second, mean over the vehicles, and the busiest one's bytes).
//! Targets (docs/scale.md): 100 vehicles at >= 100x real time, 250 at >= 40x, 1000 at >= 5x.

use cmufc_core::formation::Shape;
use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use cmufc_sitl::sim::run;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use std::path::Path;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn env<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let runs: usize = env("CMUFC_BENCH_RUNS", 3);
    let sim_s: f64 = env("CMUFC_BENCH_SIM_S", 60.0);
    let sizes: Vec<usize> = env("CMUFC_BENCH_SIZES", "5,30,100,250,1000".to_string())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let p = root.join("config/scenarios/scale-100-line.toml");
    let base = Scenario::load(&p).expect("scenario");
    let mut table: Vec<(&str, Vec<(usize, f64)>)> = Vec::new();
    println!(
        "shape    N     sim s   median x real time   ms per sim s   frames delivered/sent   radio B/s per vehicle (busiest)   frames/s per vehicle"
    );
    for (name, shape) in [
        ("line", Shape::Line),
        ("grid", Shape::Grid),
        ("nestedv", Shape::NestedV),
    ] {
        let mut series = Vec::new();
        for &n in &sizes {
            let mut sc = base.clone();
            sc.swarm.uavs = n;
            sc.swarm.shape = shape;
            sc.sim.duration_s = sim_s;
            let mut speed = Vec::new();
            let mut ratio = 0.0;
            let mut t = 0.0;
            let mut load = None;
            for _ in 0..runs {
                let r = sc.resolve(sc.seed, Controller::Cmufc, &p).expect("layout");
                let res = run(&sc, r).expect("run");
                t = res.summary.sim_time_s;
                speed.push(t / res.summary.wall_time_s);
                ratio = res.summary.radio_frames_delivered as f64
                    / res.summary.radio_frames_sent.max(1) as f64;
                load = res.summary.radio_load;
            }
            let x = median(speed);
            let (bytes, busiest, frames) = load.map_or((0.0, 0.0, 0.0), |l| {
                (l.mean_bytes_per_s, l.max_bytes_per_s, l.mean_frames_per_s)
            });
            println!(
                "{name:<8} {n:<5} {t:6.1}   {x:18.1}   {:12.2}   {ratio:21.3}   {bytes:13.0} ({busiest:7.0})           {frames:8.1}",
                1000.0 / x
            );
            series.push((n, x));
        }
        table.push((name, series));
    }
    numpy_reference(root, &sizes, sim_s);
    if let Ok(png) = std::env::var("CMUFC_BENCH_PLOT") {
        plot(root, Path::new(&png), &table).expect("plot");
        println!("plot: {png}");
    }
}

/// The numpy reference at `sizes` for each shape, `sim_s` simulated seconds (fewer at large
/// N, within its wall budget): its lines as it prints them, or why it did not run.
fn numpy_reference(root: &Path, sizes: &[usize], sim_s: f64) {
    let python = std::env::var("CMUFC_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = root.join("scripts/numpy_reference.py");
    let list: Vec<String> = sizes.iter().map(usize::to_string).collect();
    println!(
        "numpy reference (scripts/numpy_reference.py, {python}): shape N sim_s x_real_time ms_per_sim_s"
    );
    for shape in ["line", "grid", "nestedv"] {
        let out = std::process::Command::new(&python)
            .arg(&script)
            .args(["--sizes", &list.join(","), "--shape", shape])
            .args(["--sim-s", &sim_s.to_string()])
            .output();
        match out {
            Ok(o) if o.status.success() => print!("{}", String::from_utf8_lossy(&o.stdout)),
            Ok(o) => {
                let why = String::from_utf8_lossy(&o.stderr);
                println!("numpy reference skipped ({}): {}", o.status, why.trim());
                return;
            }
            Err(e) => {
                println!("numpy reference skipped: {python}: {e}");
                return;
            }
        }
    }
}

/// Speed against N on log-log axes, one line per shape, with the two targets.
fn plot(
    root: &Path,
    png: &Path,
    table: &[(&str, Vec<(usize, f64)>)],
) -> Result<(), Box<dyn std::error::Error>> {
    let font = std::fs::read(root.join("assets/DejaVuSans.ttf"))?;
    let font: &'static [u8] = Box::leak(font.into_boxed_slice());
    register_font("sans-serif", FontStyle::Normal, font).map_err(|_| "font")?;
    let area = BitMapBackend::new(png, (1000, 650)).into_drawing_area();
    area.fill(&WHITE)?;
    let pts = table.iter().flat_map(|(_, s)| s.iter());
    let y_max = pts.clone().map(|p| p.1).fold(200.0, f64::max) * 1.5;
    let y_min = pts.map(|p| p.1).fold(5.0, f64::min) / 1.5;
    let mut chart = ChartBuilder::on(&area)
        .caption(
            "cmufc lockstep sim (MAVLink included): speed against formation size",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d((4.0f64..1200.0).log_scale(), (y_min..y_max).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("vehicles N")
        .y_desc("x real time (median)")
        .label_style(("sans-serif", 15))
        .draw()?;
    let colours = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
    ];
    for ((name, s), c) in table.iter().zip(colours) {
        let line: Vec<(f64, f64)> = s.iter().map(|&(n, x)| (n as f64, x)).collect();
        chart
            .draw_series(LineSeries::new(line.clone(), c.stroke_width(2)))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart.draw_series(line.iter().map(|&p| Circle::new(p, 4, c.filled())))?;
    }
    for (n, x, label) in [
        (100.0, 100.0, "target 100x at N=100"),
        (1000.0, 5.0, "target 5x at N=1000"),
    ] {
        chart
            .draw_series(std::iter::once(TriangleMarker::new(
                (n, x),
                8,
                RED.filled(),
            )))?
            .label(label)
            .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, RED.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()?;
    area.present()?;
    Ok(())
}
