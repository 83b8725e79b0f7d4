//! Seeded noise that is a pure function of time, so the simulated autopilot's telemetry at a
//! given instant does not depend on what else was emitted before it (a bridge that requests an
//! extra message or changes a stream rate must not change every later sample).
//!
//! - [`white`]: an independent Gaussian draw per (seed, stream, time in µs);
//! - [`GaussMarkov`]: a first-order Gauss–Markov process (correlation time τ) on a fixed time
//!   grid, drawn in grid order from its own stream and linearly interpolated between grid
//!   points; extended lazily as time advances.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// SplitMix64 finaliser: a well-mixed 64-bit value from `x`.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// A seed for `stream` derived from the scenario seed.
pub fn stream_seed(seed: u64, stream: u64) -> u64 {
    mix(mix(seed) ^ stream.wrapping_mul(0xa076_1d64_78bd_642f))
}

/// Three independent standard normal draws for (`seed`, `stream`, `t_us`).
pub fn white(seed: u64, stream: u64, t_us: u64) -> Vector3<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(mix(stream_seed(seed, stream) ^ mix(t_us)));
    Vector3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    )
}

/// A 3-axis first-order Gauss–Markov process with per-axis σ, stationary from t = 0.
#[derive(Debug, Clone)]
pub struct GaussMarkov {
    rng: ChaCha8Rng,
    step_us: u64,
    decay: f64,
    sigma: Vector3<f64>,
    values: Vec<Vector3<f64>>,
}

impl GaussMarkov {
    /// A process of correlation time `tau_s` sampled every `step_us`.
    pub fn new(seed: u64, stream: u64, sigma: Vector3<f64>, tau_s: f64, step_us: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, stream));
        let first = Vector3::new(
            rng.sample::<f64, _>(StandardNormal),
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
        )
        .component_mul(&sigma);
        GaussMarkov {
            rng,
            step_us: step_us.max(1),
            decay: (-(step_us as f64 * 1e-6) / tau_s.max(1e-6)).exp(),
            sigma,
            values: vec![first],
        }
    }

    /// The process at `t_us` (any time; the same value whenever asked).
    pub fn at(&mut self, t_us: u64) -> Vector3<f64> {
        let k = (t_us / self.step_us) as usize;
        while self.values.len() < k + 2 {
            let w = Vector3::new(
                self.rng.sample::<f64, _>(StandardNormal),
                self.rng.sample(StandardNormal),
                self.rng.sample(StandardNormal),
            );
            let last = *self.values.last().expect("never empty");
            let drive = (1.0 - self.decay * self.decay).sqrt();
            self.values
                .push(last * self.decay + w.component_mul(&self.sigma) * drive);
        }
        let frac = (t_us % self.step_us) as f64 / self.step_us as f64;
        self.values[k] * (1.0 - frac) + self.values[k + 1] * frac
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn white_noise_depends_only_on_its_key() {
        assert_eq!(white(1, 24, 5_000), white(1, 24, 5_000));
        assert_ne!(white(1, 24, 5_000), white(1, 24, 5_001));
        assert_ne!(white(1, 24, 5_000), white(1, 30, 5_000));
        assert_ne!(white(1, 24, 5_000), white(2, 24, 5_000));
        // Standard normal: mean ≈ 0, variance ≈ 1 over many keys.
        let n = 20_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for t in 0..n {
            let x = white(7, 1, t * 1000).x;
            s += x;
            s2 += x * x;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }

    #[test]
    fn gauss_markov_is_a_function_of_time_with_its_sigma_and_correlation() {
        let sigma = Vector3::new(0.02, 0.02, 0.03);
        let mut a = GaussMarkov::new(3, 33, sigma, 2.0, 100_000);
        let mut b = GaussMarkov::new(3, 33, sigma, 2.0, 100_000);
        // Asked in any order, at any times: the same values.
        let late = a.at(50_000_000);
        for t in (0..50_000_000).step_by(33_333) {
            b.at(t);
        }
        assert_eq!(b.at(50_000_000), late);
        assert_eq!(a.at(1_234_567), b.at(1_234_567));
        // Stationary σ and a lag-1 s correlation of e^(-1/2).
        let n = 200_000u64;
        let xs: Vec<f64> = (0..n).map(|i| a.at(i * 100_000).x).collect();
        let var = xs.iter().map(|x| x * x).sum::<f64>() / n as f64;
        assert!((var.sqrt() / 0.02 - 1.0).abs() < 0.08, "σ {}", var.sqrt());
        let lag = 10;
        let cov = xs.windows(lag + 1).map(|w| w[0] * w[lag]).sum::<f64>() / (n - lag as u64) as f64;
        let rho = cov / var;
        assert!((rho - (-0.5f64).exp()).abs() < 0.05, "ρ {rho}");
    }
}
