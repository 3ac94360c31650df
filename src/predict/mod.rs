//! Prediction over the horizon: free responses and the step-response dynamic matrix.
//!
//! With move blocking (Δu = 0 after Nu moves) the predicted states stack as
//!   X = X_free + G ΔU,   X = (x(k+1), …, x(k+N)),  ΔU = (Δu(k), …, Δu(k+Nu−1)),
//! where X_free is the prediction with τ held at u(k−1) and G is the step-response
//! ("dynamic") matrix of the linearized model x⁺ = A_d x + B_d u:
//!   block (i, l) = S_{i−l} for i ≥ l, 0 otherwise,  S_j = Σ_{q=0..j} A_dᵠ B_d
//! (Camacho & Bordons 2007, §2.3; i, l counted from 0). The chapter's eq. 3.21 puts A^i B in
//! the blocks, which is the dynamic matrix of the velocity-form (augmented) model; with the
//! plain (A, B) and Δu as the decision it is wrong, and the loop built on it diverges.

pub mod feedback;
pub mod free_response;
pub mod step_response;

pub use feedback::{FeedbackMatrix, PrestabilizingGain};
pub use free_response::{affine_free_response, nonlinear_free_response};
pub use step_response::StepResponse;

/// Prediction and control horizons.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Horizon {
    /// N, the number of predicted intervals (≥ 1).
    pub prediction: usize,
    /// Nu, the number of free moves (1 ≤ Nu ≤ N).
    pub control: usize,
}
