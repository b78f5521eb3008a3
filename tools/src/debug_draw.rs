//! A picture of what the detector saw: the difference image with accepted
//! markers in green (cyan when the map-guided search found them; a yellow
//! dot on corner 0) and dropped candidates in red (with their quad) or
//! orange (their bounding box), predicted markers the guided search did not
//! accept in magenta, for a person to look at.

use nalgebra::Point2;
use retroloc_core::Detection;
use retroloc_core::detect::{RejectReason, Rejection};

/// An RGB picture being drawn.
pub struct DebugImage {
    img: image::RgbImage,
}

const GREEN: [u8; 3] = [40, 230, 60];
const RED: [u8; 3] = [240, 40, 40];
const ORANGE: [u8; 3] = [250, 160, 20];
const YELLOW: [u8; 3] = [255, 240, 0];
const CYAN: [u8; 3] = [40, 220, 240];
const MAGENTA: [u8; 3] = [230, 60, 230];

impl DebugImage {
    /// The difference `on - off`, brightened 2x, as the background.
    pub fn from_pair(width: u32, height: u32, on: &[u8], off: &[u8]) -> Self {
        let img = image::RgbImage::from_fn(width, height, |x, y| {
            let i = (y * width + x) as usize;
            let d = on[i].saturating_sub(off[i]).saturating_mul(2);
            image::Rgb([d, d, d])
        });
        DebugImage { img }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    }

    /// A straight line between two points (sampled every half pixel).
    fn line(&mut self, a: Point2<f64>, b: Point2<f64>, c: [u8; 3]) {
        let steps = ((b - a).norm() * 2.0).ceil().max(1.0) as usize;
        for i in 0..=steps {
            let p = a + (b - a) * (i as f64 / steps as f64);
            self.put(p.x.round() as i64, p.y.round() as i64, c);
        }
    }

    fn quad(&mut self, q: &[Point2<f64>; 4], c: [u8; 3]) {
        for k in 0..4 {
            self.line(q[k], q[(k + 1) % 4], c);
        }
    }

    /// Draws an accepted detection.
    pub fn detection(&mut self, d: &Detection) {
        self.quad(&d.corners_px, if d.guided { CYAN } else { GREEN });
        let p = d.corners_px[0];
        for dy in -1..=1 {
            for dx in -1..=1 {
                self.put(p.x.round() as i64 + dx, p.y.round() as i64 + dy, YELLOW);
            }
        }
    }

    /// Draws a dropped candidate.
    pub fn rejection(&mut self, r: &Rejection) {
        let colour = if matches!(r.reason, RejectReason::Guided { .. }) {
            MAGENTA
        } else {
            RED
        };
        match &r.quad_px {
            Some(q) => self.quad(q, colour),
            None => {
                let [x0, y0, x1, y1] = r.bbox.map(f64::from);
                let q = [
                    Point2::new(x0, y0),
                    Point2::new(x1, y0),
                    Point2::new(x1, y1),
                    Point2::new(x0, y1),
                ];
                self.quad(&q, ORANGE);
            }
        }
    }

    /// Saves as PNG.
    pub fn save(&self, path: &std::path::Path) -> Result<(), image::ImageError> {
        self.img.save(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use retroloc_core::CellGrid;

    fn detection(x0: f64, guided: bool) -> Detection {
        let c = |x: f64, y: f64| Point2::new(x0 + x, 10.0 + y);
        Detection {
            id: 1,
            grid: 4,
            cells: CellGrid::encode(4, 1).expect("valid id"),
            corners_px: [c(0.0, 0.0), c(20.0, 0.0), c(20.0, 20.0), c(0.0, 20.0)],
            corner_sigma_px: [0.1; 4],
            cells_px: Vec::new(),
            score: 1.0,
            guided,
        }
    }

    #[test]
    fn guided_detections_are_drawn_apart_from_read_ones() {
        let (w, h) = (80u32, 40u32);
        let frame = vec![0u8; (w * h) as usize];
        let mut img = DebugImage::from_pair(w, h, &frame, &frame);
        img.detection(&detection(5.0, false));
        img.detection(&detection(45.0, true));
        // The middle of each quad's top side.
        assert_eq!(img.img.get_pixel(15, 10).0, GREEN);
        assert_eq!(img.img.get_pixel(55, 10).0, CYAN);
        // Elsewhere the (black) difference image.
        assert_eq!(img.img.get_pixel(35, 30).0, [0, 0, 0]);
    }
}
