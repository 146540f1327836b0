//! Velocity step recordings of real autopilots, and how well a [`Model`] reproduces one.
//!
//! A recording (`t_s,cmd_vn,cmd_ve,cmd_vd,vn,ve,vd,alt_m`, one row per velocity sample:
//! `sitl/tests/data/calibration/README.md`) is replayed by feeding its setpoints, as they
//! were in force at each row, through the model from the recorded initial velocity. The fit
//! is judged on the whole sequence (RMS of the horizontal velocity error) and on each step
//! (the time to 90% of it, t90).

use crate::dynamics::{Horizontal, Model};

/// One row: time (s), NE velocity setpoint in force (m/s), measured NE velocity (m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Autopilot time, s.
    pub t_s: f64,
    /// Setpoint, north and east, m/s.
    pub cmd: [f64; 2],
    /// Measured velocity, north and east, m/s.
    pub vel: [f64; 2],
}

/// A whole recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// Rows in time order.
    pub samples: Vec<Sample>,
}

/// One commanded step: rows `start..end` hold the same setpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// First row with the new setpoint.
    pub start: usize,
    /// One past the last row with it.
    pub end: usize,
    /// Setpoint before and after, NE m/s.
    pub from: [f64; 2],
    /// See `from`.
    pub to: [f64; 2],
}

impl Recording {
    /// One of the recordings bundled in `sitl/tests/data/calibration/` (copied from
    /// `../shared/calibration/`), by file name.
    pub fn bundled(name: &str) -> Result<Self, String> {
        let path = format!(
            "{}/tests/data/calibration/{name}",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(&path).map_err(|e| format!("{path}: {e}"))?;
        Self::parse(&text).map_err(|e| format!("{path}: {e}"))
    }

    /// Parses the CSV text; the header names the columns (extra columns are ignored).
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut lines = text.lines().enumerate();
        let (_, header) = lines.next().ok_or("empty recording")?;
        let cols: Vec<&str> = header.split(',').map(str::trim).collect();
        let col = |name: &str| {
            cols.iter()
                .position(|c| *c == name)
                .ok_or_else(|| format!("no column {name:?} in the header"))
        };
        let idx = [
            col("t_s")?,
            col("cmd_vn")?,
            col("cmd_ve")?,
            col("vn")?,
            col("ve")?,
        ];
        let mut samples = Vec::new();
        for (n, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').collect();
            let mut x = [0.0; 5];
            for (k, &i) in idx.iter().enumerate() {
                let f = fields
                    .get(i)
                    .ok_or_else(|| format!("line {}: {} fields", n + 1, fields.len()))?;
                x[k] = f
                    .trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| format!("line {}: {f:?} is not a finite number", n + 1))?;
            }
            if samples.last().is_some_and(|s: &Sample| x[0] <= s.t_s) {
                return Err(format!("line {}: time does not increase", n + 1));
            }
            samples.push(Sample {
                t_s: x[0],
                cmd: [x[1], x[2]],
                vel: [x[3], x[4]],
            });
        }
        if samples.len() < 2 {
            return Err("fewer than two rows".into());
        }
        Ok(Self { samples })
    }

    /// The model's velocity at every row: from the first row's measured velocity, each
    /// interval flown with the setpoint in force at its start.
    pub fn replay(&self, model: &Model) -> Vec<[f64; 2]> {
        let mut h = Horizontal::settled(self.samples[0].vel);
        let mut out = Vec::with_capacity(self.samples.len());
        out.push(h.vel);
        for w in self.samples.windows(2) {
            h.step(model, w[0].cmd, w[1].t_s - w[0].t_s);
            out.push(h.vel);
        }
        out
    }

    /// RMS over the rows of |v_model − v_measured|, m/s.
    pub fn rms_error(&self, model_vel: &[[f64; 2]]) -> f64 {
        let sum: f64 = self
            .samples
            .iter()
            .zip(model_vel)
            .map(|(s, m)| (s.vel[0] - m[0]).powi(2) + (s.vel[1] - m[1]).powi(2))
            .sum();
        (sum / self.samples.len() as f64).sqrt()
    }

    /// The setpoint changes (the first row's setpoint is the "from" of the first step).
    pub fn steps(&self) -> Vec<Step> {
        let mut out = Vec::new();
        let mut start = 0;
        for i in 1..=self.samples.len() {
            if i == self.samples.len() || self.samples[i].cmd != self.samples[start].cmd {
                if start > 0 {
                    out.push(Step {
                        start,
                        end: i,
                        from: self.samples[start - 1].cmd,
                        to: self.samples[start].cmd,
                    });
                }
                start = i;
            }
        }
        out
    }

    /// Time from the step's start until `vel` first covers `fraction` of the step
    /// (projected on its direction), s; None if it never does within the step.
    pub fn time_to(&self, step: &Step, vel: &[[f64; 2]], fraction: f64) -> Option<f64> {
        let d = [step.to[0] - step.from[0], step.to[1] - step.from[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        if len2 == 0.0 {
            return None;
        }
        let t0 = self.samples[step.start].t_s;
        (step.start..step.end).find_map(|i| {
            let p = ((vel[i][0] - step.from[0]) * d[0] + (vel[i][1] - step.from[1]) * d[1]) / len2;
            (p >= fraction).then(|| self.samples[i].t_s - t0)
        })
    }

    /// The measured velocities.
    pub fn measured(&self) -> Vec<[f64; 2]> {
        self.samples.iter().map(|s| s.vel).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_finds_steps_and_refuses_bad_rows() {
        let text = "t_s,cmd_vn,cmd_ve,cmd_vd,vn,ve,vd,alt_m\n\
                    0.0,0,0,0,0,0,0,30\n0.5,1,0,0,0.5,0,0,30\n1.0,1,0,0,0.95,0,0,30\n";
        let r = Recording::parse(text).unwrap();
        let steps = r.steps();
        assert_eq!(steps.len(), 1);
        assert_eq!((steps[0].start, steps[0].end), (1, 3));
        let m = r.measured();
        assert_eq!(r.time_to(&steps[0], &m, 0.9), Some(0.5));
        assert_eq!(r.time_to(&steps[0], &m, 0.99), None);
        assert!(Recording::parse("t_s,vn\n1,2\n").is_err());
        let nan = text.replace("0.95", "NaN");
        assert!(Recording::parse(&nan).unwrap_err().contains("line 4"));
        let back = text.replace("1.0,1", "0.2,1");
        assert!(Recording::parse(&back).unwrap_err().contains("increase"));
    }
}
