//! A small drawing helper over tiny-skia: shapes in pixel coordinates on an opaque RGBA pixmap, read back
//! as the `H x W x 3` RGB bytes of [`lodac_core::Observation::image`].
//!
//! tiny-skia rasterises on the CPU with fixed-point arithmetic, so the same calls give the same bytes on
//! every machine: the determinism and re-render tests of the tasks rely on it.

use tiny_skia::{
    Color, FillRule, GradientStop, LinearGradient, Paint, PathBuilder, Pixmap, Point, Rect, Shader,
    SpreadMode, Stroke, Transform,
};

/// Smallest accepted image side.
pub const MIN_IMAGE_SIZE: u32 = 16;
/// Largest accepted image side.
pub const MAX_IMAGE_SIZE: u32 = 1024;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// An opaque drawing surface of `width x height` pixels. `(0, 0)` is the top-left corner, `y` grows down.
pub struct Canvas {
    pixmap: Option<Pixmap>,
    width: u32,
    height: u32,
}

fn paint(color: Rgb) -> Paint<'static> {
    let mut paint = Paint::default();
    paint.set_color_rgba8(color[0], color[1], color[2], 255);
    paint.anti_alias = true;
    paint
}

impl Canvas {
    /// A canvas filled with `background`. Sizes are clamped to `[1, MAX_IMAGE_SIZE]`.
    pub fn new(width: u32, height: u32, background: Rgb) -> Self {
        let width = width.clamp(1, MAX_IMAGE_SIZE);
        let height = height.clamp(1, MAX_IMAGE_SIZE);
        let mut pixmap = Pixmap::new(width, height);
        if let Some(p) = pixmap.as_mut() {
            p.fill(Color::from_rgba8(
                background[0],
                background[1],
                background[2],
                255,
            ));
        }
        Self {
            pixmap,
            width,
            height,
        }
    }

    /// A canvas whose pixel `(x, y)` (column, row from the top) is `color(x, y)`: for backgrounds computed
    /// per pixel (e.g. a ray-cast floor). Sizes are clamped as in [`Canvas::new`].
    pub fn from_fn(width: u32, height: u32, mut color: impl FnMut(u32, u32) -> Rgb) -> Self {
        let mut canvas = Self::new(width, height, [0, 0, 0]);
        let w = canvas.width;
        if let Some(p) = canvas.pixmap.as_mut() {
            for (i, px) in p.data_mut().chunks_exact_mut(4).enumerate() {
                let c = color(i as u32 % w, i as u32 / w);
                px.copy_from_slice(&[c[0], c[1], c[2], 255]);
            }
        }
        canvas
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Fills the axis-aligned rectangle `[x0, x1] x [y0, y1]`.
    pub fn rect(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, color: Rgb) {
        let (Some(pixmap), Some(rect)) = (
            self.pixmap.as_mut(),
            Rect::from_ltrb(x0.min(x1), y0.min(y1), x0.max(x1), y0.max(y1)),
        ) else {
            return;
        };
        pixmap.fill_rect(rect, &paint(color), Transform::identity(), None);
    }

    /// Fills a rectangle with a vertical linear gradient from `top` (at `y0`) to `bottom` (at `y1`).
    pub fn vertical_gradient(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, top: Rgb, bottom: Rgb) {
        let (Some(pixmap), Some(rect)) = (
            self.pixmap.as_mut(),
            Rect::from_ltrb(x0.min(x1), y0.min(y1), x0.max(x1), y0.max(y1)),
        ) else {
            return;
        };
        let shader = LinearGradient::new(
            Point::from_xy(0.0, y0),
            Point::from_xy(0.0, y1),
            vec![
                GradientStop::new(0.0, Color::from_rgba8(top[0], top[1], top[2], 255)),
                GradientStop::new(1.0, Color::from_rgba8(bottom[0], bottom[1], bottom[2], 255)),
            ],
            SpreadMode::Pad,
            Transform::identity(),
        );
        let mut p = paint(top);
        if let Some(shader) = shader {
            p.shader = shader;
        } else {
            p.shader = Shader::SolidColor(Color::from_rgba8(top[0], top[1], top[2], 255));
        }
        pixmap.fill_rect(rect, &p, Transform::identity(), None);
    }

    /// Fills a circle.
    pub fn circle(&mut self, cx: f32, cy: f32, radius: f32, color: Rgb) {
        let (Some(pixmap), Some(path)) = (
            self.pixmap.as_mut(),
            PathBuilder::from_circle(cx, cy, radius),
        ) else {
            return;
        };
        pixmap.fill_path(
            &path,
            &paint(color),
            FillRule::Winding,
            Transform::identity(),
            None,
        );
    }

    /// Strokes a circle outline of the given line width.
    pub fn ring(&mut self, cx: f32, cy: f32, radius: f32, width: f32, color: Rgb) {
        let (Some(pixmap), Some(path)) = (
            self.pixmap.as_mut(),
            PathBuilder::from_circle(cx, cy, radius),
        ) else {
            return;
        };
        let stroke = Stroke {
            width,
            ..Stroke::default()
        };
        pixmap.stroke_path(&path, &paint(color), &stroke, Transform::identity(), None);
    }

    /// Draws a segment of the given width with butt caps.
    pub fn line(&mut self, from: (f32, f32), to: (f32, f32), width: f32, color: Rgb) {
        self.segment(from, to, width, color, tiny_skia::LineCap::Butt);
    }

    /// Draws a segment of the given width with round caps (a capsule).
    pub fn capsule(&mut self, from: (f32, f32), to: (f32, f32), width: f32, color: Rgb) {
        self.segment(from, to, width, color, tiny_skia::LineCap::Round);
    }

    fn segment(
        &mut self,
        from: (f32, f32),
        to: (f32, f32),
        width: f32,
        color: Rgb,
        cap: tiny_skia::LineCap,
    ) {
        let Some(pixmap) = self.pixmap.as_mut() else {
            return;
        };
        let mut pb = PathBuilder::new();
        pb.move_to(from.0, from.1);
        pb.line_to(to.0, to.1);
        let Some(path) = pb.finish() else {
            return;
        };
        let stroke = Stroke {
            width,
            line_cap: cap,
            ..Stroke::default()
        };
        pixmap.stroke_path(&path, &paint(color), &stroke, Transform::identity(), None);
    }

    /// The pixels as `height x width x 3` row-major RGB bytes. The canvas is opaque, so the premultiplied
    /// RGBA of tiny-skia is the plain colour; alpha is dropped.
    pub fn to_rgb(&self) -> Vec<u8> {
        let n = (self.width * self.height) as usize;
        let Some(pixmap) = self.pixmap.as_ref() else {
            return vec![0; n * 3];
        };
        let mut out = Vec::with_capacity(n * 3);
        for px in pixmap.data().chunks_exact(4) {
            out.extend_from_slice(&px[..3]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn background_and_shapes_land_where_drawn() {
        let mut c = Canvas::new(16, 16, [10, 20, 30]);
        c.rect(0.0, 0.0, 4.0, 4.0, [255, 0, 0]);
        c.circle(12.0, 12.0, 3.0, [0, 255, 0]);
        let rgb = c.to_rgb();
        assert_eq!(rgb.len(), 16 * 16 * 3);
        let at = |x: usize, y: usize| &rgb[(y * 16 + x) * 3..(y * 16 + x) * 3 + 3];
        assert_eq!(at(1, 1), &[255, 0, 0]);
        assert_eq!(at(12, 12), &[0, 255, 0]);
        assert_eq!(at(8, 1), &[10, 20, 30]);
    }

    #[test]
    fn from_fn_places_pixels_row_major() {
        let c = Canvas::from_fn(3, 2, |x, y| [x as u8, y as u8, 7]);
        assert_eq!(
            c.to_rgb(),
            vec![0, 0, 7, 1, 0, 7, 2, 0, 7, 0, 1, 7, 1, 1, 7, 2, 1, 7]
        );
    }
}
