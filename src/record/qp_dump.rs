//! `--dump-qp`: one JSON object per tick with the QP MPC-RNN or MPC-QP solved, so that anyone
//! can check the solver against another one. The QP is written in standard form — soft rows as
//! their slack form ([`DenseQp::with_slacks`]), so any QP solver reads it as it is. Keys: `tick`,
//! `W`, `c`, `E`, `l`, `h` (matrices as lists of rows; ±∞ bounds as `null`), `solution`
//! (z = (ΔU, s), s the slacks), `iterations`, `status` (the primary solver's), `neurons` (rows of
//! the network's QP, one per constraint, soft rows without slacks).

use crate::control::SolveStatus;
use crate::control::rnn::DenseQp;
use nalgebra::{DMatrix, DVector};
use serde_json::{Value, json};
use std::io::{self, Write};

fn rows(m: &DMatrix<f64>) -> Value {
    Value::Array((0..m.nrows()).map(|r| json!((0..m.ncols()).map(|c| m[(r, c)]).collect::<Vec<_>>())).collect())
}

fn vector(v: &DVector<f64>) -> Value {
    json!(v.iter().map(|x| if x.is_finite() { json!(x) } else { Value::Null }).collect::<Vec<_>>())
}

/// The JSON object of one tick: `qp` and its solution `z`, written in slack form.
pub fn qp_record(tick: u64, qp: &DenseQp, z: &DVector<f64>, iterations: u32, status: SolveStatus) -> Value {
    let slacks = qp.soft_rows();
    let mut standard = DenseQp::zeros(qp.variables() + slacks, qp.rows() + 2 * slacks);
    qp.with_slacks(&mut standard);
    json!({
        "tick": tick,
        "W": rows(&standard.w),
        "c": vector(&standard.c),
        "E": rows(&standard.e),
        "l": vector(&standard.lower),
        "h": vector(&standard.upper),
        "solution": vector(&qp.slack_solution(z)),
        "iterations": iterations,
        "status": status.name(),
        "neurons": qp.rows(),
    })
}

/// Parses a record written by [`qp_record`] back into the QP and the solution.
pub fn parse_qp_record(value: &Value) -> Option<(DenseQp, DVector<f64>)> {
    let matrix = |v: &Value| -> Option<DMatrix<f64>> {
        let rows = v.as_array()?;
        let cols = rows.first().map_or(Some(0), |r| r.as_array().map(Vec::len))?;
        let mut m = DMatrix::zeros(rows.len(), cols);
        for (r, row) in rows.iter().enumerate() {
            for (c, x) in row.as_array()?.iter().enumerate() {
                m[(r, c)] = x.as_f64()?;
            }
        }
        Some(m)
    };
    let vector = |v: &Value, missing: f64| -> Option<DVector<f64>> {
        let items = v.as_array()?;
        Some(DVector::from_iterator(items.len(), items.iter().map(|x| x.as_f64().unwrap_or(missing))))
    };
    let qp = DenseQp::hard(
        matrix(&value["W"])?,
        vector(&value["c"], f64::NAN)?,
        matrix(&value["E"])?,
        vector(&value["l"], f64::NEG_INFINITY)?,
        vector(&value["h"], f64::INFINITY)?,
    );
    Some((qp, vector(&value["solution"], f64::NAN)?))
}

/// Writes records as JSON lines.
#[derive(Debug)]
pub struct QpDumpWriter<W: Write> {
    out: W,
}

impl<W: Write> QpDumpWriter<W> {
    /// A writer over `out`.
    pub fn new(out: W) -> Self {
        Self { out }
    }

    /// Appends one record and flushes.
    pub fn write(&mut self, record: &Value) -> io::Result<()> {
        serde_json::to_writer(&mut self.out, record)?;
        writeln!(self.out)?;
        self.out.flush()
    }
}
