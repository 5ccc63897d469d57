//! Query rate and miss rate of the BAgger gate against tau.
//!
//! The error predictor's `(mu, sigma)` at a step does not depend on tau, so a sweep evaluates the
//! predictor once per step ([`StepEval`]) and applies the gate's rule for each tau: the novice
//! acts iff it sent a valid command and `mu + k sigma <= tau` (the rule of
//! `core::gate::BaggerGate`); otherwise the expert acts, which is a query.
//!
//! - query rate = queries / steps;
//! - miss rate = steps where the novice acted although its true error `epsilon > tau`, over the
//!   steps whose expert action is known (the error is known only there).

use std::io::Write;
use std::path::Path;

/// A fault in sweep options or output.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error(
        "bad sweep '{0}': expected tau=FROM:TO:N with FROM <= TO and N >= 1, e.g. tau=0.05:0.5:10"
    )]
    Spec(String),
    #[error("{path}: cannot write: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// The predictor's view of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepEval {
    pub mu: f64,
    pub sigma: f64,
    /// The novice sent a fresh, valid command for this step.
    pub novice_ok: bool,
    /// `||novice - expert||` when the expert's action is known.
    pub error: Option<f64>,
}

impl StepEval {
    /// Does the gate let the novice act at this tau and k?
    pub fn novice_acts(&self, tau: f64, k: f64) -> bool {
        self.novice_ok && self.mu + k * self.sigma <= tau
    }
}

/// One line of a sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepRow {
    pub tau: f64,
    pub k: f64,
    pub steps: usize,
    pub queries: usize,
    pub query_rate: f64,
    /// Steps whose error is known.
    pub labelled: usize,
    pub misses: usize,
    /// `None` when no step has a known error.
    pub miss_rate: Option<f64>,
}

/// Parses `tau=FROM:TO:N` (or `FROM:TO:N`) into the N values from FROM to TO inclusive.
pub fn parse_sweep(spec: &str) -> Result<Vec<f64>, SweepError> {
    let bad = || SweepError::Spec(spec.to_owned());
    let body = spec.strip_prefix("tau=").unwrap_or(spec);
    let parts: Vec<&str> = body.split(':').collect();
    if parts.len() != 3 {
        return Err(bad());
    }
    let a: f64 = parts[0].trim().parse().map_err(|_| bad())?;
    let b: f64 = parts[1].trim().parse().map_err(|_| bad())?;
    let n: usize = parts[2].trim().parse().map_err(|_| bad())?;
    if !(a.is_finite() && b.is_finite()) || a > b || n == 0 || (n == 1 && a != b) {
        return Err(bad());
    }
    if n == 1 {
        return Ok(vec![a]);
    }
    Ok((0..n)
        .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
        .collect())
}

/// Evaluates the gate rule at one tau.
pub fn row(evals: &[StepEval], tau: f64, k: f64) -> SweepRow {
    let mut queries = 0usize;
    let mut labelled = 0usize;
    let mut misses = 0usize;
    for e in evals {
        let novice = e.novice_acts(tau, k);
        if !novice {
            queries += 1;
        }
        if let Some(err) = e.error {
            labelled += 1;
            if novice && err > tau {
                misses += 1;
            }
        }
    }
    let steps = evals.len();
    SweepRow {
        tau,
        k,
        steps,
        queries,
        query_rate: if steps == 0 {
            0.0
        } else {
            queries as f64 / steps as f64
        },
        labelled,
        misses,
        miss_rate: (labelled > 0).then(|| misses as f64 / labelled as f64),
    }
}

/// A row per tau.
pub fn sweep(evals: &[StepEval], taus: &[f64], k: f64) -> Vec<SweepRow> {
    taus.iter().map(|&t| row(evals, t, k)).collect()
}

/// The smallest tau whose query rate is at most `target` (exact over the steps, not limited to a
/// sweep grid); `None` when even an infinite tau queries more (steps without a valid novice
/// command are always queries).
pub fn tau_for_query_rate(evals: &[StepEval], k: f64, target: f64) -> Option<f64> {
    let n = evals.len();
    if n == 0 {
        return None;
    }
    let mut ucb: Vec<f64> = Vec::with_capacity(n);
    let mut always = 0usize;
    for e in evals {
        let u = e.mu + k * e.sigma;
        if e.novice_ok && !u.is_nan() {
            ucb.push(u);
        } else {
            always += 1;
        }
    }
    let allowed = (target * n as f64 + 1e-9).floor() as i64 - always as i64;
    if allowed < 0 {
        return None;
    }
    ucb.sort_by(f64::total_cmp);
    let m = ucb.len() as i64;
    let at_or_below = (m - allowed).max(1) as usize; // steps that must have ucb <= tau
    if ucb.is_empty() {
        return None;
    }
    Some(ucb[at_or_below - 1])
}

/// Formats rows as a fixed-width table (one or two k's side by side).
pub fn table(base: &[SweepRow], cal: Option<&[SweepRow]>) -> String {
    let mut s = String::new();
    let pct = |x: Option<f64>| {
        x.map(|v| format!("{:7.3}%", 100.0 * v))
            .unwrap_or_else(|| "     n/a".into())
    };
    match cal {
        None => {
            s.push_str(&format!(
                "{:>9} {:>9} {:>9} {:>10}\n",
                "tau", "queries", "query", "miss"
            ));
            for r in base {
                s.push_str(&format!(
                    "{:>9.4} {:>9} {:>8} {:>10}\n",
                    r.tau,
                    r.queries,
                    pct(Some(r.query_rate)),
                    pct(r.miss_rate)
                ));
            }
        }
        Some(cal) => {
            let (k0, k1) = (
                base.first().map(|r| r.k).unwrap_or(f64::NAN),
                cal.first().map(|r| r.k).unwrap_or(f64::NAN),
            );
            s.push_str(&format!(
                "{:>9} | {:^20} | {:^20}\n",
                "",
                format!("k = {k0:.3}"),
                format!("k = {k1:.3} (calibrated)")
            ));
            s.push_str(&format!(
                "{:>9} | {:>9} {:>10} | {:>9} {:>10}\n",
                "tau", "query", "miss", "query", "miss"
            ));
            for (a, b) in base.iter().zip(cal) {
                s.push_str(&format!(
                    "{:>9.4} | {:>9} {:>10} | {:>9} {:>10}\n",
                    a.tau,
                    pct(Some(a.query_rate)),
                    pct(a.miss_rate),
                    pct(Some(b.query_rate)),
                    pct(b.miss_rate)
                ));
            }
        }
    }
    s
}

/// Writes the sweep as CSV: `tau,k,steps,queries,query_rate,labelled,misses,miss_rate`, one row
/// per tau and k (miss_rate empty when unknown).
pub fn write_csv(path: &Path, rows: &[SweepRow]) -> Result<(), SweepError> {
    let io = |source| SweepError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    writeln!(
        f,
        "tau,k,steps,queries,query_rate,labelled,misses,miss_rate"
    )
    .map_err(io)?;
    for r in rows {
        writeln!(
            f,
            "{},{},{},{},{},{},{},{}",
            r.tau,
            r.k,
            r.steps,
            r.queries,
            r.query_rate,
            r.labelled,
            r.misses,
            r.miss_rate.map(|m| m.to_string()).unwrap_or_default()
        )
        .map_err(io)?;
    }
    f.flush().map_err(io)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(mu: f64, sigma: f64, ok: bool, err: Option<f64>) -> StepEval {
        StepEval {
            mu,
            sigma,
            novice_ok: ok,
            error: err,
        }
    }

    #[test]
    fn parses_specs() {
        assert_eq!(parse_sweep("tau=0:1:3").unwrap(), vec![0.0, 0.5, 1.0]);
        assert_eq!(parse_sweep("0.2:0.2:1").unwrap(), vec![0.2]);
        for bad in [
            "tau=1:0:3",
            "tau=0:1",
            "tau=0:1:0",
            "k=0:1:x",
            "tau=0:1:1",
            "tau=nan:1:2",
        ] {
            assert!(parse_sweep(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn counts_queries_and_misses() {
        let e = vec![
            ev(0.1, 0.0, true, Some(0.3)), // novice at tau >= 0.1; miss while tau < 0.3
            ev(0.5, 0.1, true, Some(0.1)), // ucb 0.7 (k=2)
            ev(0.0, 0.0, false, None),     // no novice: always a query
        ];
        let r = row(&e, 0.2, 2.0);
        assert_eq!((r.queries, r.misses, r.labelled), (2, 1, 2));
        assert_eq!(r.miss_rate, Some(0.5));
        let r = row(&e, 0.8, 2.0);
        assert_eq!((r.queries, r.misses), (1, 0));
        let r = row(&e, 0.05, 2.0);
        assert_eq!((r.queries, r.misses), (3, 0));
    }

    #[test]
    fn exact_tau_for_query_rate() {
        let e: Vec<StepEval> = (0..100)
            .map(|i| ev(i as f64 / 100.0, 0.0, true, None))
            .collect();
        let t = tau_for_query_rate(&e, 2.0, 0.25).unwrap();
        assert!(row(&e, t, 2.0).query_rate <= 0.25);
        // and it is the smallest such tau among the step values
        assert!(row(&e, t - 0.005, 2.0).query_rate > 0.25);
        let mut e2 = e.clone();
        for x in e2.iter_mut().take(30) {
            x.novice_ok = false;
        }
        assert_eq!(tau_for_query_rate(&e2, 2.0, 0.25), None);
    }
}
