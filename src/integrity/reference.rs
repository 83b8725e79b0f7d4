//! Where the drone can be: a position known without the frame at hand, carried forward in
//! time by what a multirotor can fly.
//!
//! A reference is a position, a velocity and their σ at one instant (site NED metres, m/s).
//! At a later time the drone is near the constant-velocity prediction, within the σ grown by
//! the velocity's uncertainty, plus a hard *reach* — the distance by which a vehicle limited
//! to `max_accel` and `max_speed` can have left that prediction. The reach is a bound, not a
//! σ: it follows from physics, and no estimate beyond it can be the drone.

use nalgebra::Vector3;

/// What a reference was made from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReferenceKind {
    /// The trusted track's own smoothed estimates.
    Track(u64),
    /// The vehicle's last position while GNSS was good.
    Gnss,
    /// The vehicle's own current estimate (GLOBAL_POSITION_INT without GNSS).
    Vehicle,
}

/// The vehicle's motion limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    /// m/s.
    pub max_speed_mps: f64,
    /// m/s².
    pub max_accel_mps2: f64,
}

/// A known position of the drone (site NED) with its uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// When it held, µs (the bridge's monotonic clock).
    pub t_us: i64,
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    /// 1σ per axis of `position` (m) and of `velocity` (m/s).
    pub sigma_m: Vector3<f64>,
    pub velocity_sigma_mps: Vector3<f64>,
    pub kind: ReferenceKind,
}

/// A reference carried to a later time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    pub position: Vector3<f64>,
    /// 1σ per axis, metres.
    pub sigma_m: Vector3<f64>,
    /// How far the vehicle can have left the constant-velocity prediction, metres.
    pub reach_m: f64,
    pub kind: ReferenceKind,
}

impl Reference {
    /// The reference carried to `t_us` (never backwards: an older time gives the reference).
    pub fn predict(&self, t_us: i64, k: &Kinematics) -> Prediction {
        let dt = ((t_us - self.t_us) as f64 * 1e-6).max(0.0);
        let speed = self.velocity.norm();
        let reach = (0.5 * k.max_accel_mps2 * dt * dt).min((k.max_speed_mps + speed) * dt);
        Prediction {
            position: self.position + self.velocity * dt,
            sigma_m: self
                .sigma_m
                .zip_map(&self.velocity_sigma_mps, |s, v| s.hypot(v * dt)),
            reach_m: reach,
            kind: self.kind,
        }
    }
}

impl Prediction {
    /// The largest per-axis distance from the prediction an estimate with σ `sigma` may have
    /// at `gate` σ (m).
    pub fn radius_m(&self, sigma: &Vector3<f64>, gate: f64) -> Vector3<f64> {
        self.sigma_m
            .zip_map(sigma, |a, b| gate * a.hypot(b) + self.reach_m)
    }

    /// Whether `x` (σ `sigma` per axis) can be the drone at `gate` σ.
    pub fn admits(&self, x: &Vector3<f64>, sigma: &Vector3<f64>, gate: f64) -> bool {
        let r = self.radius_m(sigma, gate);
        (0..3).all(|k| (x[k] - self.position[k]).abs() <= r[k])
    }

    /// A scalar size of the region it admits (for picking the tightest reference), metres.
    pub fn extent_m(&self, gate: f64) -> f64 {
        gate * self.sigma_m.norm() + self.reach_m
    }
}

/// The tightest of `candidates` at `t_us`.
pub fn tightest(
    candidates: impl IntoIterator<Item = Reference>,
    t_us: i64,
    k: &Kinematics,
    gate: f64,
) -> Option<Prediction> {
    candidates
        .into_iter()
        .map(|r| r.predict(t_us, k))
        .min_by(|a, b| a.extent_m(gate).total_cmp(&b.extent_m(gate)))
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: Kinematics = Kinematics {
        max_speed_mps: 20.0,
        max_accel_mps2: 8.0,
    };

    fn at(t_us: i64, p: [f64; 3], v: [f64; 3]) -> Reference {
        Reference {
            t_us,
            position: Vector3::from(p),
            velocity: Vector3::from(v),
            sigma_m: Vector3::repeat(0.5),
            velocity_sigma_mps: Vector3::repeat(0.5),
            kind: ReferenceKind::Gnss,
        }
    }

    #[test]
    fn the_reach_is_what_a_multirotor_can_fly() {
        let r = at(0, [10.0, 0.0, -5.0], [4.0, 0.0, 0.0]);
        // 1 s later: ½·8·1² = 4 m from the constant-velocity point (14, 0, -5).
        let p = r.predict(1_000_000, &K);
        assert!((p.position.x - 14.0).abs() < 1e-9);
        assert!((p.reach_m - 4.0).abs() < 1e-9);
        assert!((p.sigma_m.x - 0.5f64.hypot(0.5)).abs() < 1e-9);
        // 10 s later the speed limit binds: (20 + 4)·10 m, not ½·8·100 = 400 m.
        assert!((r.predict(10_000_000, &K).reach_m - 240.0).abs() < 1e-9);
        // Back in time: the reference itself.
        assert_eq!(r.predict(-5, &K).reach_m, 0.0);
    }

    #[test]
    fn admits_within_sigma_plus_reach_and_refuses_beyond() {
        let r = at(0, [10.0, 0.0, -5.0], [0.0; 3]);
        let p = r.predict(1_000_000, &K);
        let s = Vector3::repeat(0.5);
        // gate 4: 4·√(0.5² + 0.5² + 0.5²)... per axis 4·√(σp²(t)+σ²) + reach.
        let r_n = p.radius_m(&s, 4.0).x;
        assert!(p.admits(&Vector3::new(10.0 + r_n - 1e-6, 0.0, -5.0), &s, 4.0));
        assert!(!p.admits(&Vector3::new(10.0 + r_n + 1e-6, 0.0, -5.0), &s, 4.0));
        // A bird 30 m away one second later is out of reach.
        assert!(!p.admits(&Vector3::new(40.0, 0.0, -5.0), &s, 4.0));
    }

    #[test]
    fn the_tightest_reference_wins() {
        let fresh = at(900_000, [0.0; 3], [0.0; 3]);
        let old = at(0, [0.0; 3], [0.0; 3]);
        let p = tightest([old, fresh], 1_000_000, &K, 4.0).unwrap();
        assert!(p.reach_m < 0.05, "{p:?}");
    }
}
