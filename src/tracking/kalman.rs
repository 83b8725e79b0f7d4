//! A constant-velocity Kalman filter on the image plane.
//!
//! State [u, v, u̇, v̇] in pixels and pixels/s; measurements are blob centroids (pixels).
//! Process noise is piecewise-constant white acceleration of σ_a pixels/s² per axis.

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};

/// 2D constant-velocity Kalman filter.
#[derive(Debug, Clone, PartialEq)]
pub struct Kalman2d {
    /// State [u, v, u̇, v̇] (pixels, pixels/s).
    pub x: Vector4<f64>,
    /// State covariance.
    pub p: Matrix4<f64>,
    accel_sigma: f64,
    meas_var: f64,
}

const H: Matrix2x4<f64> = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);

impl Kalman2d {
    /// Start at pixel (u, v) with unknown velocity of σ `speed_sigma` px/s;
    /// `accel_sigma` px/s², `meas_sigma` px.
    pub fn new(u: f64, v: f64, meas_sigma: f64, speed_sigma: f64, accel_sigma: f64) -> Self {
        let mv = meas_sigma * meas_sigma;
        let sv = speed_sigma * speed_sigma;
        Kalman2d {
            x: Vector4::new(u, v, 0.0, 0.0),
            p: Matrix4::from_diagonal(&Vector4::new(mv, mv, sv, sv)),
            accel_sigma,
            meas_var: mv,
        }
    }

    /// Change the process noise (white acceleration, pixels/s², 1 σ).
    pub fn set_accel_sigma(&mut self, accel_sigma: f64) {
        self.accel_sigma = accel_sigma;
    }

    /// Change the measurement noise (pixels, 1 σ).
    pub fn set_meas_sigma(&mut self, meas_sigma: f64) {
        self.meas_var = meas_sigma * meas_sigma;
    }

    /// Process noise (white acceleration, pixels/s², 1 σ).
    pub fn accel_sigma(&self) -> f64 {
        self.accel_sigma
    }

    /// Predicted position (pixels).
    pub fn position(&self) -> Vector2<f64> {
        Vector2::new(self.x[0], self.x[1])
    }

    /// Velocity (pixels/s).
    pub fn velocity(&self) -> Vector2<f64> {
        Vector2::new(self.x[2], self.x[3])
    }

    /// Advance the state by `dt` seconds (no-op for dt ≤ 0).
    pub fn predict(&mut self, dt: f64) {
        if dt <= 0.0 || !dt.is_finite() {
            return;
        }
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        let q = self.accel_sigma * self.accel_sigma;
        let (a, b, c) = (dt.powi(4) / 4.0 * q, dt.powi(3) / 2.0 * q, dt * dt * q);
        let qm = Matrix4::new(
            a, 0.0, b, 0.0, 0.0, a, 0.0, b, b, 0.0, c, 0.0, 0.0, b, 0.0, c,
        );
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + qm;
    }

    /// Innovation covariance S = H P Hᵀ + R.
    pub fn innovation_cov(&self) -> Matrix2<f64> {
        H * self.p * H.transpose() + Matrix2::identity() * self.meas_var
    }

    /// Squared Mahalanobis distance of measurement `z` from the prediction.
    pub fn mahalanobis2(&self, z: Vector2<f64>) -> f64 {
        let y = z - self.position();
        match self.innovation_cov().try_inverse() {
            Some(si) => (y.transpose() * si * y)[(0, 0)],
            None => f64::INFINITY,
        }
    }

    /// Fuse measurement `z` (pixels).
    pub fn update(&mut self, z: Vector2<f64>) {
        let s = self.innovation_cov();
        let Some(si) = s.try_inverse() else {
            return;
        };
        let k = self.p * H.transpose() * si;
        let y = z - self.position();
        self.x += k * y;
        // Joseph form keeps P symmetric positive definite.
        let ikh = Matrix4::identity() - k * H;
        self.p = ikh * self.p * ikh.transpose()
            + k * Matrix2::identity() * self.meas_var * k.transpose();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learns_constant_velocity_and_predicts_it() {
        let mut kf = Kalman2d::new(100.0, 50.0, 0.5, 300.0, 50.0);
        let dt = 0.04;
        for k in 1..=50 {
            kf.predict(dt);
            let t = k as f64 * dt;
            kf.update(Vector2::new(100.0 + 120.0 * t, 50.0 - 40.0 * t));
        }
        assert!((kf.velocity().x - 120.0).abs() < 2.0, "{}", kf.velocity());
        assert!((kf.velocity().y + 40.0).abs() < 2.0);
        kf.predict(0.2);
        let expect = Vector2::new(100.0 + 120.0 * 2.2, 50.0 - 40.0 * 2.2);
        assert!((kf.position() - expect).norm() < 0.5, "{}", kf.position());
    }

    #[test]
    fn uncertainty_grows_while_coasting_and_shrinks_on_update() {
        let mut kf = Kalman2d::new(0.0, 0.0, 0.5, 100.0, 200.0);
        for _ in 0..10 {
            kf.predict(0.04);
            kf.update(Vector2::new(0.0, 0.0));
        }
        let s0 = kf.innovation_cov()[(0, 0)];
        for _ in 0..10 {
            kf.predict(0.04);
        }
        let s1 = kf.innovation_cov()[(0, 0)];
        assert!(s1 > 4.0 * s0, "{s0} {s1}");
        // The same offset is less surprising after coasting.
        let z = Vector2::new(3.0, 0.0);
        let coasting = kf.mahalanobis2(z);
        kf.update(Vector2::new(0.0, 0.0));
        assert!(kf.mahalanobis2(z) > coasting);
        // P stays symmetric.
        assert!((kf.p - kf.p.transpose()).abs().max() < 1e-9);
    }

    #[test]
    fn non_positive_dt_does_nothing() {
        let mut kf = Kalman2d::new(1.0, 2.0, 0.5, 100.0, 200.0);
        let before = kf.clone();
        kf.predict(0.0);
        kf.predict(-1.0);
        assert_eq!(kf, before);
    }
}
