//! `trajectory.csv`: one row per tick, nothing measured by a clock, numbers in shortest
//! round-trip form — so the same seed gives the same bytes, and integrating row k's state
//! with row k's inputs reproduces row k+1's state exactly.

use super::{FormatError, RecordError};
use crate::control::fallback::{parse_status, status_name};
use crate::control::{ControlInput, Fallback, SolveStatus};
use crate::model::{InputVector, StateVector};
use nalgebra::{Vector2, Vector3};
use std::io::{self, BufRead, Write};

/// The CSV header. The last column, `yaw_excess`, is the plant's own judgement of the
/// yaw-rate limit at the tick, max(0, |r(k)| − r_max) of the true r (rad/s), whatever the
/// controller's status said ([`crate::metrics::yaw_rate_limit`] sums it up in `summary.json`).
pub const TRAJECTORY_HEADER: &str = "tick,t,x,y,psi,u,v,r,xhat,yhat,psihat,uhat,vhat,rhat,\
tau_x,tau_y,tau_n,du_x,du_y,du_n,drift_x,drift_y,w_x,w_y,w_n,controller,iterations,status,yaw_excess";

/// Columns of [`TRAJECTORY_HEADER`].
pub const TRAJECTORY_COLUMNS: usize = 29;

/// The plant's excess of the yaw rate `r` (rad/s) over the limit `r_max` (rad/s) at one tick:
/// max(0, |r| − r_max), NaN if `r` is NaN (never hidden as 0).
pub fn yaw_excess(r: f64, r_max: f64) -> f64 {
    if r.is_nan() { f64::NAN } else { (r.abs() - r_max).max(0.0) }
}

/// One tick of a closed loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryRow {
    /// k.
    pub tick: u64,
    /// t = k·Ts (s).
    pub t: f64,
    /// The true state x(k).
    pub state: StateVector,
    /// The estimate x̂(k) the controller used.
    pub estimate: StateVector,
    /// τ(k), saturated, applied over [kTs, (k+1)Ts) (N, N, N·m).
    pub command: InputVector,
    /// Δu(k) = τ(k) − τ(k−1), with τ(−1) = 0 (N, N, N·m).
    pub delta: InputVector,
    /// Drift force b(k) over the interval (N, earth frame).
    pub drift: Vector2<f64>,
    /// Random force w(k) over the interval (N, N, N·m, body frame).
    pub random_force: Vector3<f64>,
    /// Id of the controller whose command was applied.
    pub controller: u32,
    /// Its solver iterations.
    pub iterations: u32,
    /// Its solve status.
    pub status: SolveStatus,
    /// The fallback that produced the command ([`Fallback::None`] when `status` is solved or
    /// τ was held).
    pub fallback: Fallback,
    /// The plant's yaw-rate excess max(0, |r(k)| − r_max) of the true r(k) (rad/s, r_max =
    /// `mpc.yaw_rate_max`; [`yaw_excess`]).
    pub yaw_excess: f64,
}

/// Writes f64 so that parsing gives back the same bits (Rust's `{:?}` is the shortest
/// representation that round-trips).
fn push_number(line: &mut String, value: f64) {
    use std::fmt::Write as _;
    let _ = write!(line, "{value:?},");
}

impl TrajectoryRow {
    /// The CSV line (without newline).
    pub fn to_csv(&self) -> String {
        use std::fmt::Write as _;
        let mut line = String::with_capacity(512);
        let _ = write!(line, "{},", self.tick);
        push_number(&mut line, self.t);
        for v in self.state.iter().chain(self.estimate.iter()) {
            push_number(&mut line, *v);
        }
        for v in self.command.iter().chain(self.delta.iter()).chain(self.drift.iter()).chain(self.random_force.iter()) {
            push_number(&mut line, *v);
        }
        let _ = write!(line, "{},{},{},", self.controller, self.iterations, status_name(self.status, self.fallback));
        let _ = write!(line, "{:?}", self.yaw_excess);
        line
    }

    /// Parses a line written by [`Self::to_csv`].
    pub fn from_csv(line: &str) -> Result<Self, FormatError> {
        let fields: Vec<&str> = line.trim_end().split(',').collect();
        if fields.len() != TRAJECTORY_COLUMNS {
            return Err(FormatError::new(format!("expected {TRAJECTORY_COLUMNS} fields, found {}", fields.len())));
        }
        let bad = |i: usize, e: &dyn std::fmt::Display| FormatError::new(format!("field {i} `{}`: {e}", fields[i]));
        let num = |i: usize| fields[i].parse::<f64>().map_err(|e| bad(i, &e));
        let int = |i: usize| fields[i].parse::<u64>().map_err(|e| bad(i, &e));
        let status =
            parse_status(fields[27]).ok_or_else(|| FormatError::new(format!("unknown status `{}`", fields[27])))?;
        let mut values = [0.0; 23];
        for (j, slot) in values.iter_mut().enumerate() {
            *slot = num(j + 2)?;
        }
        Ok(Self {
            tick: int(0)?,
            t: num(1)?,
            state: StateVector::from_column_slice(&values[0..6]),
            estimate: StateVector::from_column_slice(&values[6..12]),
            command: InputVector::from_column_slice(&values[12..15]),
            delta: InputVector::from_column_slice(&values[15..18]),
            drift: Vector2::from_column_slice(&values[18..20]),
            random_force: Vector3::from_column_slice(&values[20..23]),
            controller: u32::try_from(int(25)?).map_err(|e| bad(25, &e))?,
            iterations: u32::try_from(int(26)?).map_err(|e| bad(26, &e))?,
            status: status.0,
            fallback: status.1,
            yaw_excess: num(28)?,
        })
    }
}

/// Streams rows to a CSV file, flushing each so that a killed run keeps every completed tick.
#[derive(Debug)]
pub struct TrajectoryWriter<W: Write> {
    out: W,
}

impl<W: Write> TrajectoryWriter<W> {
    /// Writes the header.
    pub fn new(mut out: W) -> io::Result<Self> {
        writeln!(out, "{TRAJECTORY_HEADER}")?;
        out.flush()?;
        Ok(Self { out })
    }

    /// Appends one row and flushes.
    pub fn write(&mut self, row: &TrajectoryRow) -> io::Result<()> {
        writeln!(self.out, "{}", row.to_csv())?;
        self.out.flush()
    }
}

/// Reads a trajectory CSV.
pub fn read_trajectory(input: impl BufRead) -> Result<Vec<TrajectoryRow>, RecordError> {
    let mut rows = Vec::new();
    for (i, line) in input.lines().enumerate() {
        let line = line.map_err(RecordError::Read)?;
        if i == 0 {
            if line.trim_end() != TRAJECTORY_HEADER {
                return Err(FormatError::at_line(1, "not a trajectory.csv: unexpected header").into());
            }
            continue;
        }
        let row = TrajectoryRow::from_csv(&line).map_err(|e| FormatError { line: Some(i + 1), ..e })?;
        rows.push(row);
    }
    Ok(rows)
}

/// Reads the trajectory CSV at `path`; errors name it.
pub fn read_trajectory_file(path: &std::path::Path) -> Result<Vec<TrajectoryRow>, RecordError> {
    let file = std::fs::File::open(path).map_err(super::file_error(path))?;
    read_trajectory(std::io::BufReader::new(file)).map_err(|e| e.in_file(path))
}

/// What the controller saw at each recorded tick: x̂(k), the set-point and the applied
/// τ(k−1) (zero before the first tick) — the inputs to replay a controller on a recording.
/// The disturbance estimate d̂ is not recorded: it is zero here, so these are a run's inputs
/// only with `estimator.disturbance = "none"` (replay refuses the others).
pub fn controller_inputs(rows: &[TrajectoryRow], reference: &StateVector) -> Vec<ControlInput> {
    controller_inputs_along(rows, &crate::control::ReferencePath::new(*reference, false, 0.0))
}

/// [`controller_inputs`] for a reference that may move: x_ref(k) at row k.
pub fn controller_inputs_along(rows: &[TrajectoryRow], reference: &crate::control::ReferencePath) -> Vec<ControlInput> {
    let mut previous = InputVector::zeros();
    rows.iter()
        .map(|row| {
            let input = ControlInput {
                tick: row.tick,
                estimate: row.estimate,
                reference: reference.at(row.tick),
                applied_previous: previous,
                disturbance: InputVector::zeros(),
            };
            previous = row.command;
            input
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_names_every_column_and_yaw_excess_round_trips() {
        let names: Vec<&str> = TRAJECTORY_HEADER.split(',').collect();
        assert_eq!(names.len(), TRAJECTORY_COLUMNS);
        assert_eq!(
            names[27..],
            ["status", "yaw_excess"],
            "yaw_excess is appended: readers by position keep status at 27"
        );
        assert_eq!(yaw_excess(-0.3, 0.25), 0.3 - 0.25);
        assert_eq!(yaw_excess(0.2, 0.25), 0.0);
        assert!(yaw_excess(f64::NAN, 0.25).is_nan(), "a NaN yaw rate is not hidden as 0");
        let row = TrajectoryRow {
            tick: 3,
            t: 0.6,
            state: StateVector::from_fn(|i, _| 0.1 * i as f64 - 0.2),
            estimate: StateVector::zeros(),
            command: InputVector::new(1.0, -2.0, 0.5),
            delta: InputVector::zeros(),
            drift: Vector2::zeros(),
            random_force: Vector3::zeros(),
            controller: 1,
            iterations: 4,
            status: SolveStatus::Solved,
            fallback: Fallback::None,
            yaw_excess: yaw_excess(0.3, 0.1),
        };
        let line = row.to_csv();
        assert_eq!(line.split(',').count(), TRAJECTORY_COLUMNS);
        assert_eq!(TrajectoryRow::from_csv(&line).unwrap(), row);
    }
}
