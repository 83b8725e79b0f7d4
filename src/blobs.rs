//! Blobs: what the detector reports for one moving object in one frame, and the pixel
//! rectangles they and the tracker's search windows are made of. A leaf module: the
//! detector ([`crate::vision`]) makes them, the tracker ([`crate::tracking`]) consumes them.

/// One detected moving object, measured at full resolution.
///
/// Coordinates are full-resolution image pixels whatever the processing scale: origin at the
/// top-left corner, u right, v down, the centre of pixel column `i` at `i + 0.5`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Centroid column, pixels (coverage-weighted, sub-pixel).
    pub u: f64,
    /// Centroid row, pixels.
    pub v: f64,
    /// Silhouette area, pixels²: Σ of per-pixel coverage estimated from the difference to
    /// the background (boundary pixels count fractionally).
    pub area: f64,
    /// Silhouette area for ranging, pixels²: Σ coverage from the compositing equation with
    /// each pixel's own background value, pixels counted as fully covered only where they
    /// and their 8 neighbours all show ≥ 75 % coverage (see `vision::measure`). Positive.
    pub silhouette: f64,
    /// Pixels above the detection threshold (the plain blob pixel count), pixels.
    pub pixels: u32,
    /// Bounding box of the above-threshold pixels: left column, top row, width, height.
    pub x: i32,
    pub y: i32,
    pub w: i32,
    pub h: i32,
    /// Contrast against the background, grey levels (median over the blob's interior).
    pub contrast: f64,
    /// −1 when the object is darker than the background, +1 when brighter, 0 mixed.
    pub polarity: i8,
    /// Share (0–1) of the pixels around the object whose background is as dark (bright) as
    /// the object itself, within the detection threshold: the difference to the background
    /// cannot see the object there, so a silhouette reaching there reads short by about this
    /// share (a dark drone half in front of dark trees). 0 in front of the sky.
    pub unseen_share: f64,
}

impl Blob {
    /// Bounding box as (x0, y0, x1, y1) with exclusive right/bottom edges, pixels.
    pub fn bounds(&self) -> (i32, i32, i32, i32) {
        (self.x, self.y, self.x + self.w, self.y + self.h)
    }
}

/// Axis-aligned pixel rectangle `[x, x+w) × [y, y+h)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelRect {
    pub x: i32,
    pub y: i32,
    pub w: i32,
    pub h: i32,
}

impl PixelRect {
    /// Rectangle grown by `m` pixels on every side and clipped to a `width`×`height` image.
    pub fn grown_clipped(&self, m: i32, width: i32, height: i32) -> PixelRect {
        let x0 = (self.x - m).clamp(0, width);
        let y0 = (self.y - m).clamp(0, height);
        let x1 = (self.x + self.w + m).clamp(0, width);
        let y1 = (self.y + self.h + m).clamp(0, height);
        PixelRect {
            x: x0,
            y: y0,
            w: x1 - x0,
            h: y1 - y0,
        }
    }

    /// Whether the rectangles overlap or touch.
    pub fn touches(&self, o: &PixelRect) -> bool {
        self.x <= o.x + o.w
            && o.x <= self.x + self.w
            && self.y <= o.y + o.h
            && o.y <= self.y + self.h
    }

    /// Smallest rectangle holding both.
    pub fn union(&self, o: &PixelRect) -> PixelRect {
        let x0 = self.x.min(o.x);
        let y0 = self.y.min(o.y);
        let x1 = (self.x + self.w).max(o.x + o.w);
        let y1 = (self.y + self.h).max(o.y + o.h);
        PixelRect {
            x: x0,
            y: y0,
            w: x1 - x0,
            h: y1 - y0,
        }
    }

    /// Whether pixel (`x`, `y`) lies inside.
    pub fn contains(&self, x: i32, y: i32) -> bool {
        (self.x..self.x + self.w).contains(&x) && (self.y..self.y + self.h).contains(&y)
    }

    /// Number of pixels.
    pub fn area(&self) -> i64 {
        self.w.max(0) as i64 * self.h.max(0) as i64
    }
}

/// Merge rectangles that touch until none do.
pub fn merge_touching(mut rects: Vec<PixelRect>) -> Vec<PixelRect> {
    let mut merged = true;
    while merged {
        merged = false;
        let mut out: Vec<PixelRect> = Vec::with_capacity(rects.len());
        for r in rects {
            if let Some(o) = out.iter_mut().find(|o| o.touches(&r)) {
                *o = o.union(&r);
                merged = true;
            } else {
                out.push(r);
            }
        }
        rects = out;
    }
    rects
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rectangles_grow_clip_and_merge() {
        let r = PixelRect {
            x: 2,
            y: 3,
            w: 4,
            h: 4,
        };
        assert_eq!(
            r.grown_clipped(5, 20, 10),
            PixelRect {
                x: 0,
                y: 0,
                w: 11,
                h: 10
            }
        );
        let a = PixelRect {
            x: 0,
            y: 0,
            w: 5,
            h: 5,
        };
        let b = PixelRect {
            x: 5,
            y: 5,
            w: 2,
            h: 2,
        };
        let c = PixelRect {
            x: 30,
            y: 30,
            w: 2,
            h: 2,
        };
        let d = PixelRect {
            x: 6,
            y: 0,
            w: 1,
            h: 1,
        };
        let m = merge_touching(vec![a, c, b, d]);
        assert_eq!(m.len(), 2);
        assert!(m.contains(&PixelRect {
            x: 0,
            y: 0,
            w: 7,
            h: 7
        }));
        assert!(m.contains(&c));
    }
}
