//! Scoring detections against the renderer's truth (the accuracy targets).

use serde::Serialize;

use super::render::RenderTruth;

/// One detection to score: frame index, centroid (pixels) and area (pixels²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub frame: u64,
    pub u: f64,
    pub v: f64,
    pub area: f64,
}

/// Accuracy of a run against the truth.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct VisionScore {
    /// Frames after start-up in which the drone is visible.
    pub visible_frames: u64,
    /// Of those, frames with a detection on the drone.
    pub covered_frames: u64,
    /// covered / visible.
    pub coverage: f64,
    /// Detections not on the drone (outside its true box grown by 2 px).
    pub off_drone: u64,
    /// Of those, detections nearer the bird than the drone.
    pub on_bird: u64,
    /// Detections in frames where the drone is not visible.
    pub while_invisible: u64,
    /// Centroid error of detections on the drone, pixels: median, 95th percentile, max.
    pub centroid_median_px: f64,
    pub centroid_p95_px: f64,
    pub centroid_max_px: f64,
    /// Relative area error |area / true − 1|: median and 95th percentile.
    pub area_median: f64,
    pub area_p95: f64,
    /// Signed median area error (area / true − 1): the bias.
    pub area_bias: f64,
    /// Errors kept for pooling across runs.
    #[serde(skip)]
    pub centroid_errors: Vec<f64>,
    #[serde(skip)]
    pub area_errors: Vec<f64>,
}

/// Quantile `q` (0..1) of `v` (sorted in place); NaN when empty.
pub fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos - pos.floor());
    if i + 1 < v.len() {
        v[i] * (1.0 - f) + v[i + 1] * f
    } else {
        v[i]
    }
}

impl VisionScore {
    /// Score `detections` against `truth` (indexed by frame), ignoring frames captured before
    /// `startup_s` seconds at `fps`.
    pub fn score(
        truth: &[RenderTruth],
        detections: &[Detection],
        fps: f64,
        startup_s: f64,
    ) -> VisionScore {
        let first = (startup_s * fps).ceil() as u64;
        let mut s = VisionScore::default();
        let mut by_frame = vec![None; truth.len()];
        for d in detections {
            if let Some(slot) = by_frame.get_mut(d.frame as usize) {
                *slot = Some(*d);
            }
        }
        let mut signed = Vec::new();
        for (k, t) in truth.iter().enumerate() {
            if (k as u64) < first {
                continue;
            }
            let visible = t.drone.as_ref().is_some_and(|d| d.visible());
            if visible {
                s.visible_frames += 1;
            }
            let Some(det) = by_frame[k] else {
                continue;
            };
            let Some(d) = t.drone.as_ref().filter(|_| visible) else {
                s.while_invisible += 1;
                continue;
            };
            let (x, y, w, h) = d.bbox;
            let inside = det.u >= x as f64 - 2.0
                && det.u <= (x + w) as f64 + 2.0
                && det.v >= y as f64 - 2.0
                && det.v <= (y + h) as f64 + 2.0;
            if !inside {
                s.off_drone += 1;
                let to_drone = (det.u - d.u).hypot(det.v - d.v);
                if t.birds
                    .iter()
                    .any(|b| (det.u - b.u).hypot(det.v - b.v) < to_drone)
                {
                    s.on_bird += 1;
                }
                continue;
            }
            s.covered_frames += 1;
            s.centroid_errors.push((det.u - d.u).hypot(det.v - d.v));
            let rel = det.area / d.area - 1.0;
            s.area_errors.push(rel.abs());
            signed.push(rel);
        }
        s.finish(&mut signed);
        s
    }

    fn finish(&mut self, signed: &mut [f64]) {
        self.coverage = self.covered_frames as f64 / (self.visible_frames.max(1)) as f64;
        let mut c = self.centroid_errors.clone();
        self.centroid_median_px = quantile(&mut c, 0.5);
        self.centroid_p95_px = quantile(&mut c, 0.95);
        self.centroid_max_px = c.last().copied().unwrap_or(f64::NAN);
        let mut a = self.area_errors.clone();
        self.area_median = quantile(&mut a, 0.5);
        self.area_p95 = quantile(&mut a, 0.95);
        self.area_bias = quantile(signed, 0.5);
    }

    /// Pool several runs (errors concatenated, counts summed).
    pub fn pool(runs: &[VisionScore]) -> VisionScore {
        let mut s = VisionScore::default();
        for r in runs {
            s.visible_frames += r.visible_frames;
            s.covered_frames += r.covered_frames;
            s.off_drone += r.off_drone;
            s.on_bird += r.on_bird;
            s.while_invisible += r.while_invisible;
            s.centroid_errors.extend(&r.centroid_errors);
            s.area_errors.extend(&r.area_errors);
        }
        // The pooled bias is the mean of the runs' biases (signed errors are not kept).
        let mut bias: Vec<f64> = runs
            .iter()
            .map(|r| r.area_bias)
            .filter(|b| b.is_finite())
            .collect();
        s.finish(&mut bias);
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate() {
        let mut v = vec![3.0, 1.0, 2.0, 4.0];
        assert_eq!(quantile(&mut v, 0.5), 2.5);
        assert_eq!(quantile(&mut v, 1.0), 4.0);
        assert!(quantile(&mut [], 0.5).is_nan());
    }
}
