//! Latency quantiles in bounded memory.

/// Histogram of latencies: an HDR histogram of ns from 1 µs to 1 h, to 1 µs or 0.1 %
/// (whichever is larger) and in a fixed ~0.2 MB (the 1 µs-bin array it replaces took 4 MB).
/// A latency beyond 1 h counts as 1 h.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    hist: hdrhistogram::Histogram<u64>,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            hist: hdrhistogram::Histogram::new_with_bounds(1_000, Self::MAX_NS, 3)
                .expect("valid HDR histogram bounds"),
        }
    }
}

impl LatencyHistogram {
    const MAX_NS: u64 = 3_600_000_000_000;
    /// Record a latency, in s.
    pub fn push(&mut self, s: f64) {
        let ns = if s.is_finite() && s > 0.0 {
            ((s * 1e9) as u64).clamp(1_000, Self::MAX_NS)
        } else {
            1_000
        };
        self.hist.saturating_record(ns);
    }
    /// Quantile `q` (0..=1), in s (the highest value equivalent to it at the histogram's
    /// precision); `None` without data.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        (!self.hist.is_empty()).then(|| self.hist.value_at_quantile(q) as f64 * 1e-9)
    }
    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }
}

#[cfg(test)]
mod tests {
    use super::LatencyHistogram;

    /// Quantiles within the histogram's 3 significant digits, from µs to minutes, and no
    /// data no quantile.
    #[test]
    fn latency_quantiles_are_within_a_thousandth() {
        let mut h = LatencyHistogram::default();
        assert_eq!(h.quantile(0.5), None);
        for k in 1..=1000 {
            h.push(k as f64 * 1e-3);
        }
        assert_eq!(h.count(), 1000);
        for (q, want) in [(0.5, 0.5), (0.99, 0.99), (1.0, 1.0)] {
            let got = h.quantile(q).unwrap();
            assert!((got - want).abs() <= 1e-3 * want, "q {q}: {got} vs {want}");
        }
        let mut h = LatencyHistogram::default();
        h.push(42e-6);
        h.push(120.0);
        // Resolution: 1 µs or 0.1 %, whichever is larger.
        assert!((h.quantile(0.5).unwrap() - 42e-6).abs() <= 1e-6);
        assert!((h.quantile(1.0).unwrap() - 120.0).abs() < 0.2);
        // Its fixed size, for the doc comment's figure.
        let bytes = h.hist.distinct_values() * std::mem::size_of::<u64>();
        println!("latency histogram: {bytes} bytes");
        assert!(bytes < 512 * 1024, "{bytes}");
    }
}
