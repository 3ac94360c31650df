//! The chapter's published numbers (Tables 3.2–3.7 of `shared/seed/`), shown beside ours.
//! Its "MSE", "steady-state tracking error" and "tracking error cost" are estimation-error
//! metrics (x − x̂); see [`crate::metrics`]. MPC-QP is ours, not the chapter's: `None`.

use crate::control::Scheme;

/// Table 3.2: MSE of (x, y, ψ) over 100 ticks.
pub fn mse(scheme: Scheme) -> Option<[f64; 3]> {
    match scheme {
        Scheme::Lmpc => Some([0.0074, 0.0987, 0.1049]),
        Scheme::Nmpc => Some([4.9461e-4, 3.0781e-4, 0.0011]),
        Scheme::Rnn => Some([3.5321e-4, 2.2462e-4, 9.2110e-4]),
        Scheme::Qp => None,
    }
}

/// Table 3.3: steady-state error of (x, y, ψ).
pub fn steady_state(scheme: Scheme) -> Option<[f64; 3]> {
    match scheme {
        Scheme::Lmpc => Some([0.0015, 0.0580, 0.0253]),
        Scheme::Nmpc => Some([0.0005, 0.0035, 0.0008]),
        Scheme::Rnn => Some([0.0007, 0.0003, 0.0013]),
        Scheme::Qp => None,
    }
}

/// Table 3.4: tracking error cost of (x, y, ψ).
pub fn error_cost(scheme: Scheme) -> Option<[f64; 3]> {
    match scheme {
        Scheme::Lmpc => Some([0.5081, 0.3666, 0.0536]),
        Scheme::Nmpc => Some([0.8395, 0.4269, 0.0406]),
        Scheme::Rnn => Some([0.5602, 0.3524, 0.0293]),
        Scheme::Qp => None,
    }
}

/// Table 3.5: performance runtime per tick (s), MATLAB on a 2.67 GHz quad core.
pub fn runtime_s(scheme: Scheme) -> Option<f64> {
    match scheme {
        Scheme::Lmpc => Some(0.0002),
        Scheme::Nmpc => Some(0.0912),
        Scheme::Rnn => Some(0.0079),
        Scheme::Qp => None,
    }
}

/// Table 3.6: average control cost of (X, Y, N) and the total.
pub fn control_cost(scheme: Scheme) -> Option<([f64; 3], f64)> {
    match scheme {
        Scheme::Lmpc => Some(([400.88, 120.03, 121.76], 642.67)),
        // The table prints "1.5291 × 10" for N; the total 512.94 confirms 15.291.
        Scheme::Nmpc => Some(([340.96, 156.69, 15.291], 512.94)),
        Scheme::Rnn => Some(([370.56, 242.82, 109.10], 722.48)),
        Scheme::Qp => None,
    }
}

/// Table 3.7: runtime per tick (s) for N = 8…11 and Nu = 1, 3, 5 (NMPC and MPC-RNN only).
pub fn horizon_runtime_s(scheme: Scheme, horizon: usize, control: usize) -> Option<f64> {
    let column = horizon.checked_sub(8).filter(|&c| c < 4)?;
    let row: [f64; 4] = match (scheme, control) {
        (Scheme::Rnn, 1) => [0.0078, 0.0079, 0.0087, 0.0097],
        (Scheme::Nmpc, 1) => [0.0649, 0.0912, 0.1170, 0.1301],
        (Scheme::Rnn, 3) => [0.0082, 0.0084, 0.0090, 0.0110],
        (Scheme::Nmpc, 3) => [0.3168, 0.3550, 0.5432, 0.9932],
        (Scheme::Rnn, 5) => [0.0103, 0.0111, 0.0113, 0.0125],
        (Scheme::Nmpc, 5) => [2.0691, 2.1964, 2.2005, 2.3705],
        _ => return None,
    };
    Some(row[column])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_cost_totals_add_up() {
        for scheme in Scheme::ALL {
            let Some((parts, total)) = control_cost(scheme) else { continue };
            assert!((parts.iter().sum::<f64>() - total).abs() < 0.02, "{scheme}");
        }
    }
}
