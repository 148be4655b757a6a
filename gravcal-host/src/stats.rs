//! Summary statistics of angular errors, as the paper reports them (mean, median, P90, P95).

/// Mean, median, P90, P95 and max of a set of errors (degrees), and how many there were.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    /// Number of values.
    pub n: usize,
    /// Arithmetic mean.
    pub mean: f64,
    /// 50th percentile.
    pub median: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Largest value.
    pub max: f64,
}

impl ErrorStats {
    /// Statistics of `values`; non-finite values are dropped. All zeros (n = 0) when empty.
    pub fn of(values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        Self {
            n,
            mean: v.iter().sum::<f64>() / n as f64,
            median: percentile_sorted(&v, 50.0),
            p90: percentile_sorted(&v, 90.0),
            p95: percentile_sorted(&v, 95.0),
            max: v[n - 1],
        }
    }
}

/// The `p`-th percentile (0-100) of sorted values, linearly interpolated between closest ranks
/// (numpy's default), so results compare with the usual tools.
pub fn percentile_sorted(sorted: &[f64], p: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0],
        n => {
            let pos = (p.clamp(0.0, 100.0) / 100.0) * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            let frac = pos - lo as f64;
            sorted[lo] + (sorted[hi] - sorted[lo]) * frac
        }
    }
}

/// A mean and its standard error clustered by group (e.g. frames by scene: frames of one
/// scene are not independent draws, a new scene is).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ClusteredMean {
    /// Values.
    pub n: usize,
    /// Groups among them.
    pub groups: usize,
    /// Mean over all values.
    pub mean: f64,
    /// `SE² = G/(G−1) · Σ_g (Σ_{i∈g} xᵢ − n_g·mean)² / n²` over the `G` groups; `None` with
    /// fewer than two groups.
    pub se: Option<f64>,
}

/// The mean of `values` and its group-clustered standard error (`group[i]` is the group of
/// `values[i]`, any numbering); `None` when empty. Panics if the lengths differ.
pub fn clustered_mean(values: &[f64], group: &[usize]) -> Option<ClusteredMean> {
    assert_eq!(values.len(), group.len(), "one group per value");
    if values.is_empty() {
        return None;
    }
    let mut sums = std::collections::BTreeMap::<usize, (f64, usize)>::new();
    for (&v, &g) in values.iter().zip(group) {
        let e = sums.entry(g).or_default();
        e.0 += v;
        e.1 += 1;
    }
    let n = values.len() as f64;
    let mean = sums.values().map(|s| s.0).sum::<f64>() / n;
    let g = sums.len();
    let se = (g >= 2).then(|| {
        let ss: f64 = sums
            .values()
            .map(|&(sum, k)| (sum - k as f64 * mean).powi(2))
            .sum();
        (g as f64 / (g as f64 - 1.0) * ss).sqrt() / n
    });
    Some(ClusteredMean {
        n: values.len(),
        groups: g,
        mean,
        se,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clustered_mean_of_groups() {
        assert_eq!(clustered_mean(&[], &[]), None);
        let one = clustered_mean(&[1.0, 3.0], &[7, 7]).unwrap();
        assert_eq!((one.n, one.groups, one.mean, one.se), (2, 1, 2.0, None));
        // Three groups, sums -2, -2, 3.4 of two values each: mean -0.1, and
        // SE² = 3/2 · (1.8² + 1.8² + 3.6²) / 36 = 0.81.
        let c = clustered_mean(&[-1.0, -1.0, -1.0, -1.0, 1.7, 1.7], &[0, 0, 5, 5, 2, 2]).unwrap();
        assert_eq!((c.n, c.groups), (6, 3));
        assert!((c.mean + 0.1).abs() < 1e-12);
        assert!((c.se.unwrap() - 0.9).abs() < 1e-12, "{c:?}");
        // No spread between groups: SE 0.
        assert_eq!(
            clustered_mean(&[0.5; 4], &[0, 1, 2, 3]).unwrap().se,
            Some(0.0)
        );
    }

    #[test]
    fn percentiles_match_numpy() {
        let s = ErrorStats::of(&[4.0, 1.0, 3.0, 2.0, f64::NAN]);
        assert_eq!(s.n, 4);
        assert_eq!(s.mean, 2.5);
        assert_eq!(s.median, 2.5);
        assert!((s.p90 - 3.7).abs() < 1e-12);
        assert!((s.p95 - 3.85).abs() < 1e-12);
        assert_eq!(s.max, 4.0);
        assert_eq!(ErrorStats::of(&[]).n, 0);
    }
}
