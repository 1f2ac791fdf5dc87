//! The paper's metrics (`docs/networks.md`): MAE and RMSE per output, MSE, and Keras's "accuracy" on
//! a two-output regression model, which is categorical accuracy — reported here as "argmax
//! agreement" — beside the paper's own numbers.

use std::fmt::Write as _;

/// Metrics of predictions against demonstrated targets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Metrics {
    /// Rows compared.
    pub rows: usize,
    /// Mean absolute error, (linear, angular).
    pub mae: [f64; 2],
    /// Root mean squared error, (linear, angular).
    pub rmse: [f64; 2],
    /// Mean squared error over both outputs (the training loss).
    pub mse: f64,
    /// Fraction of rows where `argmax(pred) == argmax(target)` (ties go to the first output).
    pub argmax: f64,
}

fn argmax(v: [f32; 2]) -> usize {
    usize::from(v[1] > v[0])
}

/// Computes the metrics; `pred` and `target` have the same length.
pub fn compute(pred: &[[f32; 2]], target: &[[f32; 2]]) -> Metrics {
    let n = pred.len().min(target.len());
    let (mut abs, mut sq, mut agree) = ([0f64; 2], [0f64; 2], 0usize);
    for (p, t) in pred.iter().zip(target) {
        for k in 0..2 {
            let d = f64::from(p[k]) - f64::from(t[k]);
            abs[k] += d.abs();
            sq[k] += d * d;
        }
        agree += usize::from(argmax(*p) == argmax(*t));
    }
    let d = n.max(1) as f64;
    Metrics {
        rows: n,
        mae: [abs[0] / d, abs[1] / d],
        rmse: [(sq[0] / d).sqrt(), (sq[1] / d).sqrt()],
        mse: (sq[0] + sq[1]) / (2.0 * d),
        argmax: agree as f64 / d,
    }
}

/// The paper's test-set numbers (24,516 rows): (MAE, RMSE) for (linear, angular).
pub fn paper_test(arch: &str) -> Option<([f64; 2], [f64; 2])> {
    match arch {
        "mlp" => Some(([0.090, 0.162], [0.142, 0.247])),
        "cnn" => Some(([0.010, 0.183], [0.148, 0.258])),
        _ => None,
    }
}

/// The paper's validation accuracy and loss.
pub fn paper_validation(arch: &str) -> Option<(f64, f64)> {
    match arch {
        "mlp" => Some((0.907, 0.025)),
        "cnn" => Some((0.884, 0.038)),
        _ => None,
    }
}

/// A table of `m` beside the paper's numbers for `arch` (`mlp`, `cnn`, or anything else for
/// none).
pub fn table(arch: &str, m: &Metrics) -> String {
    let mut s = String::new();
    let paper = paper_test(arch);
    let cell = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.3}"));
    let _ = writeln!(s, "{:<18} {:>9} {:>9}", "", "ours", "paper");
    let _ = writeln!(s, "{:-<38}", "");
    for (name, k) in [("linear", 0), ("angular", 1)] {
        let _ = writeln!(
            s,
            "{:<18} {:>9.3} {:>9}",
            format!("MAE {name}"),
            m.mae[k],
            cell(paper.map(|p| p.0[k]))
        );
        let _ = writeln!(
            s,
            "{:<18} {:>9.3} {:>9}",
            format!("RMSE {name}"),
            m.rmse[k],
            cell(paper.map(|p| p.1[k]))
        );
    }
    let pv = paper_validation(arch);
    let _ = writeln!(
        s,
        "{:<18} {:>9.3} {:>9}  (paper: validation)",
        "loss (MSE)",
        m.mse,
        cell(pv.map(|p| p.1))
    );
    let _ = writeln!(
        s,
        "{:<18} {:>9.3} {:>9}  (paper: validation \"accuracy\")",
        "argmax agreement",
        m.argmax,
        cell(pv.map(|p| p.0))
    );
    let _ = writeln!(s, "rows: {}", m.rows);
    s
}

/// The metrics as JSON.
pub fn json(m: &Metrics) -> serde_json::Value {
    serde_json::json!({
        "rows": m.rows,
        "mae": {"linear": m.mae[0], "angular": m.mae[1]},
        "rmse": {"linear": m.rmse[0], "angular": m.rmse[1]},
        "mse": m.mse,
        "argmax_agreement": m.argmax,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_by_hand() {
        let pred = [[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]];
        let target = [[1.0, 0.0], [1.0, 0.0], [0.6, 0.8]];
        let m = compute(&pred, &target);
        assert_eq!(m.rows, 3);
        assert!((m.mae[0] - (0.0 + 0.5 + 0.6) / 3.0).abs() < 1e-6);
        assert!((m.mae[1] - (0.0 + 0.5 + 0.2) / 3.0).abs() < 1e-6);
        assert!((m.rmse[0] - ((0.25 + 0.36) / 3.0f64).sqrt()).abs() < 1e-6);
        // Row 2 ties, so its argmax is the first output, as the target's; row 3 agrees on the second.
        assert!((m.argmax - 1.0).abs() < 1e-9);
        let m = compute(&[[0.0, 1.0]], &[[1.0, 0.0]]);
        assert_eq!(m.argmax, 0.0);
        assert!(table("mlp", &m).contains("0.162"));
    }
}
