//! `vega render`: one frame's annotation as the paper's Fig. 3, a single PNG-ready RGB image.
//!
//! Left: the RGB frame with the object goals' boxes and labels. Middle: the BEV map (observed free space
//! white, occupied and unobserved black) with the robot at the bottom centre — robot x (forward) points up
//! the image and robot y (left) to the left, as a driver sees the scene. Right: the signed ESDF as a colour
//! map (turbo for clearance ≥ 0, warmer = more room; the darkest blues for negative values, a black zero
//! contour) with every goal (marker + index) and its MPPI trajectory in the goal's colour (dashed when it
//! collides, hollow marker when the goal is not reached), metric axes, and a colour bar.
//!
//! Pure: a function of its input, no IO (the command writes the PNG). Text is the public-domain 8×8 bitmap
//! font of `font8x8` scaled 2×; lines and markers are anti-aliased through a coverage mask, so every goal
//! path is blended once however many segments it has.

use image::{Rgb, RgbImage};
use vega_geometry::{CellClass, ClassGrid, Esdf};
use vega_goals::{Goal, GoalKind};

/// Height of the three panels in pixels; the BEV panels are this tall for the longer side of the domain.
pub const PANEL_HEIGHT: u32 = 600;
/// The RGB panel is at most this wide (very wide frames are scaled to fit).
pub const MAX_RGB_WIDTH: u32 = 900;
/// Text scale of labels and ticks (8 px glyphs → 16 px).
pub const TEXT_SCALE: u32 = 2;
/// ESDF values are mapped over [max(min, −ESDF_VMIN_CAP), min(max, ESDF_VMAX_CAP)] metres.
pub const ESDF_VMIN_CAP: f64 = 2.0;
pub const ESDF_VMAX_CAP: f64 = 4.0;
/// Fraction of the colour map used for negative ESDF values (the dark-blue end of turbo).
const NEGATIVE_SHARE: f64 = 0.2;

const MARGIN_LEFT: u32 = 40;
const MARGIN_RIGHT: u32 = 30;
const MARGIN_TOP: u32 = 24;
const FIGURE_TITLE_H: u32 = 44;
const PANEL_TITLE_H: u32 = 40;
/// Room left of a BEV panel for its x tick labels and the rotated axis label.
const AXIS_GAP: u32 = 110;
const COLORBAR_GAP: u32 = 22;
const COLORBAR_W: u32 = 26;
const COLORBAR_LABELS_W: u32 = 100;
/// Below the panels: tick labels, axis label, legend.
const BOTTOM_H: u32 = 150;

const WHITE: [u8; 3] = [255, 255, 255];
const BLACK: [u8; 3] = [0, 0, 0];
const INK: [u8; 3] = [30, 30, 30];
const FRAME: [u8; 3] = [60, 60, 60];
const EMPTY: [u8; 3] = [200, 200, 200];
const DROPPED: [u8; 3] = [150, 150, 150];
const ROBOT: [u8; 3] = [220, 20, 60];

/// Distinct goal colours (tab10, then 10 more of the same weight), chosen to stand out on white, on an RGB
/// frame and — with the black outline every path gets — on the turbo ESDF.
const PALETTE: [[u8; 3]; 20] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
    [174, 199, 232],
    [255, 187, 120],
    [152, 223, 138],
    [255, 152, 150],
    [197, 176, 213],
    [196, 156, 148],
    [247, 182, 210],
    [219, 219, 141],
    [158, 218, 229],
    [255, 255, 255],
];

/// The colour of goal `index`.
pub fn goal_colour(index: u32) -> [u8; 3] {
    PALETTE[index as usize % PALETTE.len()]
}

/// One goal as drawn: where it is, what it is, and its trajectory with the planner's verdicts.
#[derive(Clone, Debug)]
pub struct RenderGoal<'a> {
    pub index: u32,
    pub kind: GoalKind,
    pub label: Option<&'a str>,
    /// Image box `[x1, y1, x2, y2]` in pixels of the frame (object goals).
    pub bbox: Option<[f32; 4]>,
    /// Robot-frame waypoint (metres).
    pub waypoint: [f32; 2],
    /// Robot-frame trajectory (metres), start first; may be empty.
    pub path: &'a [[f32; 2]],
    pub reached: bool,
    pub collision: bool,
}

impl<'a> RenderGoal<'a> {
    #[allow(dead_code)] // for callers holding kernel goals (the CLI renders shard records)
    pub fn from_goal(goal: &'a Goal, path: &'a [[f32; 2]], reached: bool, collision: bool) -> Self {
        Self {
            index: goal.index,
            kind: goal.kind,
            label: goal.label.as_deref(),
            bbox: goal.bbox,
            waypoint: goal.waypoint,
            path,
            reached,
            collision,
        }
    }
}

/// Everything one figure shows.
#[derive(Clone, Debug)]
pub struct RenderInput<'a> {
    /// H×W×3 row-major RGB of the frame.
    pub rgb: &'a [u8],
    pub width: u32,
    pub height: u32,
    pub classes: &'a ClassGrid,
    pub esdf: &'a Esdf,
    pub goals: &'a [RenderGoal<'a>],
    /// Detections that did not become goals (drawn as grey dashed boxes), label and box.
    pub dropped: &'a [(&'a str, [f32; 4])],
    /// Optional line above the panels (e.g. source and frame id).
    pub title: Option<&'a str>,
}

/// A rectangle of the figure in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    pub x: u32,
    pub y: u32,
    pub w: u32,
    pub h: u32,
}

impl Rect {
    fn contains(&self, px: f64, py: f64) -> bool {
        px >= self.x as f64 && py >= self.y as f64 && px < (self.x + self.w) as f64 && py < (self.y + self.h) as f64
    }
}

/// Where everything goes; a pure function of the input's sizes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FigureLayout {
    pub width: u32,
    pub height: u32,
    pub rgb: Rect,
    pub bev: Rect,
    pub esdf: Rect,
    pub colorbar: Rect,
    /// Pixels per metre of the BEV panels.
    pub px_per_m: f64,
    /// Robot-frame extent of the BEV domain: x ∈ [x_min, x_max] (up), y ∈ [y_min, y_max] (left).
    pub x_min: f64,
    pub x_max: f64,
    pub y_min: f64,
    pub y_max: f64,
}

impl FigureLayout {
    /// Pixel position of robot-frame `(x, y)` in a BEV panel (`panel` is `self.bev` or `self.esdf`).
    pub fn to_px(&self, panel: Rect, x: f64, y: f64) -> (f64, f64) {
        (panel.x as f64 + (self.y_max - y) * self.px_per_m, panel.y as f64 + (self.x_max - x) * self.px_per_m)
    }

    /// Robot-frame point at the centre of figure pixel `(px, py)` (absolute coordinates) of a BEV panel.
    pub fn to_world(&self, panel: Rect, px: u32, py: u32) -> (f64, f64) {
        let x = self.x_max - (py as f64 + 0.5 - panel.y as f64) / self.px_per_m;
        let y = self.y_max - (px as f64 + 0.5 - panel.x as f64) / self.px_per_m;
        (x, y)
    }
}

fn rgb_valid(input: &RenderInput) -> bool {
    input.width > 0
        && input.height > 0
        && (input.width as usize).checked_mul(input.height as usize).and_then(|n| n.checked_mul(3))
            == Some(input.rgb.len())
}

fn maps_valid(input: &RenderInput) -> bool {
    let s = input.classes.spec;
    s == input.esdf.spec
        && s.nx >= 2
        && s.ny >= 2
        && s.resolution.is_finite()
        && s.resolution > 0.0
        && s.origin_x.is_finite()
        && s.origin_y.is_finite()
        && input.classes.data.len() == s.len()
        && input.esdf.data.len() == s.len()
}

/// The layout of the figure for `input`.
pub fn figure_layout(input: &RenderInput) -> FigureLayout {
    let (rgb_w, rgb_h) = if rgb_valid(input) {
        let aspect = input.width as f64 / input.height as f64;
        let w = (PANEL_HEIGHT as f64 * aspect).round();
        if w <= MAX_RGB_WIDTH as f64 {
            (w.max(1.0) as u32, PANEL_HEIGHT)
        } else {
            (MAX_RGB_WIDTH, ((MAX_RGB_WIDTH as f64 / aspect).round() as u32).max(1))
        }
    } else {
        (PANEL_HEIGHT * 4 / 3, PANEL_HEIGHT)
    };
    let s = input.classes.spec;
    let (x_min, y_min, res) = (s.origin_x as f64, s.origin_y as f64, s.resolution as f64);
    let (x_ext, y_ext) =
        if maps_valid(input) { (s.nx as f64 * res, s.ny as f64 * res) } else { (10.0, 10.0) };
    let (x_min, y_min) = if maps_valid(input) { (x_min, y_min) } else { (0.0, -5.0) };
    let px_per_m = PANEL_HEIGHT as f64 / x_ext.max(y_ext);
    let bev_w = ((y_ext * px_per_m).round() as u32).max(1);
    let bev_h = ((x_ext * px_per_m).round() as u32).max(1);
    let top = MARGIN_TOP + if input.title.is_some() { FIGURE_TITLE_H } else { 0 } + PANEL_TITLE_H;
    let rgb = Rect { x: MARGIN_LEFT, y: top + (PANEL_HEIGHT - rgb_h) / 2, w: rgb_w, h: rgb_h };
    let bev = Rect { x: rgb.x + rgb.w + AXIS_GAP, y: top, w: bev_w, h: bev_h };
    let esdf = Rect { x: bev.x + bev.w + AXIS_GAP, y: top, w: bev_w, h: bev_h };
    let colorbar = Rect { x: esdf.x + esdf.w + COLORBAR_GAP, y: top, w: COLORBAR_W, h: bev_h };
    FigureLayout {
        width: colorbar.x + colorbar.w + COLORBAR_LABELS_W + MARGIN_RIGHT,
        height: top + PANEL_HEIGHT.max(bev_h) + BOTTOM_H,
        rgb,
        bev,
        esdf,
        colorbar,
        px_per_m,
        x_min,
        x_max: x_min + x_ext,
        y_min,
        y_max: y_min + y_ext,
    }
}

/// Renders the figure.
pub fn render_figure(input: &RenderInput) -> RgbImage {
    let layout = figure_layout(input);
    let mut img = RgbImage::from_pixel(layout.width, layout.height, Rgb(WHITE));
    let mut mask = Mask::new(layout.width, layout.height);

    if let Some(title) = input.title {
        let w = text_width(title, 3);
        let x = (layout.width.saturating_sub(w) / 2) as i64;
        draw_text(&mut img, x, MARGIN_TOP as i64, title, 3, INK);
    }
    let title_y = layout.bev.y as i64 - PANEL_TITLE_H as i64 + 8;
    let centred_title = |img: &mut RgbImage, r: Rect, s: &str| {
        let x = r.x as i64 + (r.w as i64 - text_width(s, TEXT_SCALE) as i64) / 2;
        draw_text_bold(img, x, title_y, s, TEXT_SCALE, INK);
    };
    centred_title(&mut img, layout.rgb, "RGB frame and goal boxes");
    centred_title(&mut img, layout.bev, "BEV map (free / occupied+unknown)");
    centred_title(&mut img, layout.esdf, "ESDF and MPPI trajectories");

    draw_rgb_panel(&mut img, &mut mask, input, &layout);
    if maps_valid(input) {
        let (vmin, vmax) = esdf_range(input.esdf);
        draw_bev_panel(&mut img, input, &layout);
        draw_esdf_panel(&mut img, input, &layout, vmin, vmax);
        draw_robot(&mut img, &mut mask, &layout, layout.bev);
        draw_goals(&mut img, &mut mask, input, &layout);
        draw_robot(&mut img, &mut mask, &layout, layout.esdf);
        draw_colorbar(&mut img, &layout, vmin, vmax);
    } else {
        for r in [layout.bev, layout.esdf] {
            fill_rect(&mut img, r.x as i64, r.y as i64, r.w as i64, r.h as i64, EMPTY);
            let msg = "no valid map";
            let x = r.x as i64 + (r.w as i64 - text_width(msg, TEXT_SCALE) as i64) / 2;
            draw_text(&mut img, x, (r.y + r.h / 2) as i64 - 8, msg, TEXT_SCALE, INK);
        }
    }
    for r in [layout.bev, layout.esdf] {
        draw_axes(&mut img, &layout, r);
        stroke_rect(&mut img, r, 2, FRAME);
    }
    stroke_rect(&mut img, layout.rgb, 2, FRAME);
    draw_legend(&mut img, &mut mask, &layout);
    img
}

// ---------------------------------------------------------------------------------------------------------
// Panels
// ---------------------------------------------------------------------------------------------------------

fn draw_rgb_panel(img: &mut RgbImage, mask: &mut Mask, input: &RenderInput, layout: &FigureLayout) {
    let r = layout.rgb;
    if !rgb_valid(input) {
        fill_rect(img, r.x as i64, r.y as i64, r.w as i64, r.h as i64, EMPTY);
        let msg = "no image";
        let x = r.x as i64 + (r.w as i64 - text_width(msg, TEXT_SCALE) as i64) / 2;
        draw_text(img, x, (r.y + r.h / 2) as i64 - 8, msg, TEXT_SCALE, INK);
        return;
    }
    // Bilinear resampling of the frame into the panel.
    let (w, h) = (input.width as usize, input.height as usize);
    let sx = w as f64 / r.w as f64;
    let sy = h as f64 / r.h as f64;
    for py in 0..r.h {
        let fy = ((py as f64 + 0.5) * sy - 0.5).clamp(0.0, (h - 1) as f64);
        let y0 = fy.floor() as usize;
        let y1 = (y0 + 1).min(h - 1);
        let ty = fy - y0 as f64;
        for px in 0..r.w {
            let fx = ((px as f64 + 0.5) * sx - 0.5).clamp(0.0, (w - 1) as f64);
            let x0 = fx.floor() as usize;
            let x1 = (x0 + 1).min(w - 1);
            let tx = fx - x0 as f64;
            let mut c = [0u8; 3];
            for (k, ck) in c.iter_mut().enumerate() {
                let v = |x: usize, y: usize| input.rgb[(y * w + x) * 3 + k] as f64;
                let top = v(x0, y0) * (1.0 - tx) + v(x1, y0) * tx;
                let bottom = v(x0, y1) * (1.0 - tx) + v(x1, y1) * tx;
                *ck = (top * (1.0 - ty) + bottom * ty).round().clamp(0.0, 255.0) as u8;
            }
            img.put_pixel(r.x + px, r.y + py, Rgb(c));
        }
    }
    let scale = r.w as f64 / input.width as f64;
    let to_panel = |b: [f32; 4]| -> Option<[f64; 4]> {
        if b.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let clip = |v: f64, lo: f64, hi: f64| v.clamp(lo, hi);
        let (x0, y0) = (r.x as f64, r.y as f64);
        let (x1, y1) = ((r.x + r.w) as f64 - 1.0, (r.y + r.h) as f64 - 1.0);
        let q = [
            clip(x0 + b[0] as f64 * scale, x0, x1),
            clip(y0 + b[1] as f64 * scale, y0, y1),
            clip(x0 + b[2] as f64 * scale, x0, x1),
            clip(y0 + b[3] as f64 * scale, y0, y1),
        ];
        (q[2] > q[0] && q[3] > q[1]).then_some(q)
    };
    for (label, bbox) in input.dropped {
        let Some(q) = to_panel(*bbox) else { continue };
        mask.clear();
        let corners = [(q[0], q[1]), (q[2], q[1]), (q[2], q[3]), (q[0], q[3]), (q[0], q[1])];
        mask.polyline(&corners, 1.0, Some((10.0, 6.0)), r);
        mask.blend_into(img, DROPPED, 1.0);
        let text = format!("{label} (dropped)");
        draw_tag(img, q[0] as i64, q[1] as i64, &text, DROPPED, r);
    }
    for g in input.goals.iter().filter(|g| g.kind == GoalKind::Object) {
        let Some(q) = g.bbox.and_then(to_panel) else { continue };
        let colour = goal_colour(g.index);
        mask.clear();
        let corners = [(q[0], q[1]), (q[2], q[1]), (q[2], q[3]), (q[0], q[3]), (q[0], q[1])];
        mask.polyline(&corners, 2.5, None, r);
        mask.blend_into(img, BLACK, 0.6);
        mask.clear();
        mask.polyline(&corners, 1.5, None, r);
        mask.blend_into(img, colour, 1.0);
        let text = match g.label {
            Some(l) => format!("{} {l}", g.index),
            None => g.index.to_string(),
        };
        draw_tag(img, q[0] as i64, q[1] as i64, &text, colour, r);
    }
}

/// A filled label tag whose bottom-left sits at `(x, y)` (moved inside `clip`).
fn draw_tag(img: &mut RgbImage, x: i64, y: i64, text: &str, colour: [u8; 3], clip: Rect) {
    let s = TEXT_SCALE;
    let (tw, th) = (text_width(text, s) as i64 + 8, 8 * s as i64 + 6);
    let mut tx = x;
    let mut ty = y - th;
    if ty < clip.y as i64 {
        ty = y.max(clip.y as i64);
    }
    tx = tx.min((clip.x + clip.w) as i64 - tw).max(clip.x as i64);
    fill_rect(img, tx, ty, tw, th, colour);
    let ink = if luminance(colour) > 140.0 { BLACK } else { WHITE };
    draw_text(img, tx + 4, ty + 3, text, s, ink);
}

fn draw_bev_panel(img: &mut RgbImage, input: &RenderInput, layout: &FigureLayout) {
    let r = layout.bev;
    let spec = input.classes.spec;
    for py in 0..r.h {
        for px in 0..r.w {
            let (x, y) = layout.to_world(r, r.x + px, r.y + py);
            let c = match spec.cell_of(x as f32, y as f32) {
                Some((ix, iy)) => match CellClass::from_u8(input.classes.at(ix, iy)) {
                    Some(CellClass::Free) => WHITE,
                    Some(CellClass::Occupied) => BLACK,
                    Some(CellClass::Unknown) => BLACK,
                    None => EMPTY,
                },
                None => EMPTY,
            };
            img.put_pixel(r.x + px, r.y + py, Rgb(c));
        }
    }
}

/// The value range of the colour map.
fn esdf_range(esdf: &Esdf) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &v in &esdf.data {
        if v.is_finite() {
            lo = lo.min(v as f64);
            hi = hi.max(v as f64);
        }
    }
    let vmin = if lo < -1e-6 { lo.max(-ESDF_VMIN_CAP) } else { -0.5 };
    let vmax = if hi > 1e-6 { hi.min(ESDF_VMAX_CAP) } else { 1.0 };
    (vmin, vmax)
}

/// Position in `[0, 1]` of an ESDF value on the colour map: negative values on the first
/// `NEGATIVE_SHARE`, clearance on the rest.
fn esdf_t(v: f64, vmin: f64, vmax: f64) -> f64 {
    if !v.is_finite() {
        return 0.0;
    }
    if v < 0.0 {
        NEGATIVE_SHARE * (1.0 - (v / vmin).clamp(0.0, 1.0))
    } else {
        NEGATIVE_SHARE + (1.0 - NEGATIVE_SHARE) * (v / vmax).clamp(0.0, 1.0)
    }
}

/// The colour of map position `t`: turbo (Mikhailov 2019, polynomial fit) above `NEGATIVE_SHARE` for
/// clearance (blue → red as it grows), a desaturated dark slate ramp below it for negative (occupied /
/// unobserved) space, so the sign change reads at a glance even without the zero contour.
fn esdf_colour(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    if t < NEGATIVE_SHARE {
        let f = t / NEGATIVE_SHARE;
        let (lo, hi) = ([12.0, 12.0, 28.0], [78.0, 86.0, 118.0]);
        return [0, 1, 2].map(|k| (lo[k] + (hi[k] - lo[k]) * f).round() as u8);
    }
    let c = turbo(0.08 + 0.92 * (t - NEGATIVE_SHARE) / (1.0 - NEGATIVE_SHARE));
    c.map(|v| (v * 255.0).round() as u8)
}

fn turbo(t: f64) -> [f64; 3] {
    let r = 0.13572138 + t * (4.61539260 + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    let g = 0.09140261 + t * (2.19418839 + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    let b = 0.10667330 + t * (12.64194608 + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    [r.clamp(0.0, 1.0), g.clamp(0.0, 1.0), b.clamp(0.0, 1.0)]
}

fn draw_esdf_panel(img: &mut RgbImage, input: &RenderInput, layout: &FigureLayout, vmin: f64, vmax: f64) {
    let r = layout.esdf;
    let (w, h) = (r.w as usize, r.h as usize);
    let mut values = vec![f64::NAN; w * h];
    for py in 0..r.h {
        for px in 0..r.w {
            let (x, y) = layout.to_world(r, r.x + px, r.y + py);
            let v = input.esdf.bilinear(x, y).unwrap_or(f64::NAN);
            values[py as usize * w + px as usize] = v;
            let c = if v.is_finite() { esdf_colour(esdf_t(v, vmin, vmax)) } else { EMPTY };
            img.put_pixel(r.x + px, r.y + py, Rgb(c));
        }
    }
    // Zero contour: a pixel whose sign differs from its right or lower neighbour.
    for py in 0..h {
        for px in 0..w {
            let v = values[py * w + px];
            if !v.is_finite() {
                continue;
            }
            let differs = |u: f64| u.is_finite() && ((u < 0.0) != (v < 0.0));
            let right = px + 1 < w && differs(values[py * w + px + 1]);
            let down = py + 1 < h && differs(values[(py + 1) * w + px]);
            if right || down {
                img.put_pixel(r.x + px as u32, r.y + py as u32, Rgb(BLACK));
            }
        }
    }
}

fn draw_goals(img: &mut RgbImage, mask: &mut Mask, input: &RenderInput, layout: &FigureLayout) {
    let r = layout.esdf;
    let to_px = |p: [f32; 2]| layout.to_px(r, p[0] as f64, p[1] as f64);
    // Paths first (so markers stay on top): a black outline, then the goal's colour.
    for g in input.goals {
        let pts: Vec<(f64, f64)> =
            g.path.iter().filter(|p| p[0].is_finite() && p[1].is_finite()).map(|&p| to_px(p)).collect();
        if pts.len() < 2 {
            continue;
        }
        let dash = g.collision.then_some((12.0, 8.0));
        mask.clear();
        mask.polyline(&pts, 2.6, dash, r);
        mask.blend_into(img, BLACK, 0.85);
        mask.clear();
        mask.polyline(&pts, 1.5, dash, r);
        mask.blend_into(img, goal_colour(g.index), 1.0);
    }
    for g in input.goals {
        if !(g.waypoint[0].is_finite() && g.waypoint[1].is_finite()) {
            continue;
        }
        let (cx, cy) = to_px(g.waypoint);
        if !r.contains(cx, cy) {
            continue;
        }
        let colour = goal_colour(g.index);
        draw_marker(img, mask, g.kind, cx, cy, 9.0, colour, g.reached, r);
        let text = g.index.to_string();
        let (tw, th) = (text_width(&text, TEXT_SCALE) as i64, 16i64);
        let mut tx = cx as i64 + 10;
        let mut ty = cy as i64 - th - 6;
        if tx + tw + 4 > (r.x + r.w) as i64 {
            tx = cx as i64 - 10 - tw;
        }
        if ty < r.y as i64 {
            ty = cy as i64 + 8;
        }
        blend_rect(img, tx - 3, ty - 2, tw + 6, th + 4, BLACK, 0.55);
        draw_text(img, tx, ty, &text, TEXT_SCALE, WHITE);
    }
}

/// A goal marker: disc (object) or diamond (free space); filled when reached, a ring otherwise.
#[allow(clippy::too_many_arguments)]
fn draw_marker(
    img: &mut RgbImage,
    mask: &mut Mask,
    kind: GoalKind,
    cx: f64,
    cy: f64,
    radius: f64,
    colour: [u8; 3],
    filled: bool,
    clip: Rect,
) {
    let shape = |mask: &mut Mask, rad: f64| match kind {
        GoalKind::Object => mask.disc(cx, cy, rad, clip),
        GoalKind::FreeSpace => {
            let d = rad * 1.3;
            mask.convex(&[(cx, cy - d), (cx + d, cy), (cx, cy + d), (cx - d, cy)], clip)
        }
    };
    mask.clear();
    shape(mask, radius + 2.0);
    mask.blend_into(img, BLACK, 1.0);
    mask.clear();
    shape(mask, radius);
    mask.blend_into(img, colour, 1.0);
    if !filled {
        mask.clear();
        shape(mask, radius - 4.0);
        mask.blend_into(img, WHITE, 1.0);
    }
}

fn draw_robot(img: &mut RgbImage, mask: &mut Mask, layout: &FigureLayout, panel: Rect) {
    // A triangle pointing along +x with its base on the robot origin, 0.5 m long.
    let (bx, by) = layout.to_px(panel, 0.0, 0.0);
    let len = 0.5 * layout.px_per_m;
    let half = 0.22 * layout.px_per_m;
    let tri = [(bx, by - len), (bx + half, by), (bx - half, by)];
    mask.clear();
    let grow = [(bx, by - len - 3.0), (bx + half + 3.0, by + 1.5), (bx - half - 3.0, by + 1.5)];
    mask.convex(&grow, panel);
    mask.blend_into(img, WHITE, 1.0);
    mask.clear();
    mask.convex(&tri, panel);
    mask.blend_into(img, ROBOT, 1.0);
}

fn nice_step(extent: f64, target_ticks: f64) -> f64 {
    let raw = (extent / target_ticks).max(1e-9);
    let mag = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * mag >= raw * (1.0 - 1e-6) {
            return m * mag;
        }
    }
    10.0 * mag
}

fn tick_label(v: f64, step: f64) -> String {
    let v = if v.abs() < step * 1e-6 { 0.0 } else { v };
    if step >= 1.0 - 1e-9 && (step - step.round()).abs() < 1e-9 {
        format!("{:.0}", v)
    } else {
        format!("{:.1}", v)
    }
}

fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut k = (lo / step - 1e-9).ceil() as i64;
    loop {
        let v = k as f64 * step;
        if v > hi + step * 1e-9 || out.len() > 1000 {
            break;
        }
        out.push(v);
        k += 1;
    }
    out
}

fn draw_axes(img: &mut RgbImage, layout: &FigureLayout, r: Rect) {
    let s = TEXT_SCALE as i64;
    // x (forward) on the vertical axis, ticks on the left.
    let step_x = nice_step(layout.x_max - layout.x_min, 5.0);
    let mut widest = 0i64;
    for v in ticks(layout.x_min, layout.x_max, step_x) {
        let (_, py) = layout.to_px(r, v, layout.y_max);
        let py = py.round() as i64;
        fill_rect(img, r.x as i64 - 8, py - 1, 8, 2, INK);
        let t = tick_label(v, step_x);
        let tw = text_width(&t, TEXT_SCALE) as i64;
        widest = widest.max(tw);
        draw_text(img, r.x as i64 - 12 - tw, (py - 4 * s).clamp(r.y as i64 - 4 * s, (r.y + r.h) as i64), &t, TEXT_SCALE, INK);
    }
    let label = "x [m] (forward)";
    let lh = text_width(label, TEXT_SCALE) as i64;
    draw_text_vertical(img, r.x as i64 - 12 - widest - 12 - 8 * s, (r.y + r.h / 2) as i64 + lh / 2, label, TEXT_SCALE, INK);
    // y (left) on the horizontal axis, decreasing to the right.
    let step_y = nice_step(layout.y_max - layout.y_min, 5.0);
    let bottom = (r.y + r.h) as i64;
    for v in ticks(layout.y_min, layout.y_max, step_y) {
        let (px, _) = layout.to_px(r, layout.x_min, v);
        let px = px.round() as i64;
        fill_rect(img, px - 1, bottom, 2, 8, INK);
        let t = tick_label(v, step_y);
        let tw = text_width(&t, TEXT_SCALE) as i64;
        draw_text(img, px - tw / 2, bottom + 12, &t, TEXT_SCALE, INK);
    }
    let label = "y [m] (left)";
    let lw = text_width(label, TEXT_SCALE) as i64;
    draw_text(img, r.x as i64 + (r.w as i64 - lw) / 2, bottom + 12 + 8 * s + 10, label, TEXT_SCALE, INK);
}

fn draw_colorbar(img: &mut RgbImage, layout: &FigureLayout, vmin: f64, vmax: f64) {
    let r = layout.colorbar;
    for py in 0..r.h {
        let t = 1.0 - (py as f64 + 0.5) / r.h as f64;
        let c = esdf_colour(t);
        for px in 0..r.w {
            img.put_pixel(r.x + px, r.y + py, Rgb(c));
        }
    }
    stroke_rect(img, r, 1, FRAME);
    let value_py = |v: f64| r.y as f64 + (1.0 - esdf_t(v, vmin, vmax)) * r.h as f64;
    let step = nice_step(vmax, 4.0);
    let mut values = ticks(0.0, vmax, step);
    let neg_step = nice_step(-vmin, 2.0);
    values.extend(ticks(vmin, -neg_step * 0.999, neg_step));
    values.sort_by(f64::total_cmp);
    let s = TEXT_SCALE as i64;
    for v in values {
        let py = value_py(v).round() as i64;
        fill_rect(img, (r.x + r.w) as i64, py - 1, 7, 2, INK);
        let t = tick_label(v, step.min(neg_step));
        draw_text(img, (r.x + r.w) as i64 + 11, py - 4 * s, &t, TEXT_SCALE, INK);
    }
    let label = "ESDF [m]";
    let lh = text_width(label, TEXT_SCALE) as i64;
    draw_text_vertical(
        img,
        (r.x + r.w) as i64 + 11 + 5 * 8 * s,
        (r.y + r.h / 2) as i64 + lh / 2,
        label,
        TEXT_SCALE,
        INK,
    );
}

fn draw_legend(img: &mut RgbImage, mask: &mut Mask, layout: &FigureLayout) {
    let s = TEXT_SCALE as i64;
    let y = layout.height as i64 - 46;
    let items: [(&str, u8); 7] = [
        ("robot", 6),
        ("object goal", 0),
        ("free-space goal", 1),
        ("goal not reached", 2),
        ("collision-free path", 3),
        ("colliding path", 4),
        ("occupied / unknown", 5),
    ];
    let sym_w = 44i64;
    let gap = 40i64;
    let total: i64 = items.iter().map(|(t, _)| sym_w + 8 + text_width(t, TEXT_SCALE) as i64 + gap).sum::<i64>() - gap;
    let mut x = (layout.width as i64 - total) / 2;
    let clip = Rect { x: 0, y: 0, w: layout.width, h: layout.height };
    let grey = [90, 90, 90];
    for (text, kind) in items {
        let (cx, cy) = (x as f64 + sym_w as f64 / 2.0, y as f64 + 4.0 * s as f64);
        match kind {
            0 => draw_marker(img, mask, GoalKind::Object, cx, cy, 9.0, grey, true, clip),
            1 => draw_marker(img, mask, GoalKind::FreeSpace, cx, cy, 9.0, grey, true, clip),
            2 => draw_marker(img, mask, GoalKind::Object, cx, cy, 9.0, grey, false, clip),
            3 | 4 => {
                let pts = [(x as f64 + 2.0, cy), (x as f64 + sym_w as f64 - 2.0, cy)];
                let dash = (kind == 4).then_some((12.0, 8.0));
                mask.clear();
                mask.polyline(&pts, 2.6, dash, clip);
                mask.blend_into(img, BLACK, 0.85);
                mask.clear();
                mask.polyline(&pts, 1.5, dash, clip);
                mask.blend_into(img, goal_colour(0), 1.0);
            }
            5 => fill_rect(img, x + 8, y, sym_w - 16, 8 * s, BLACK),
            _ => {
                let tri = [(cx, cy - 10.0), (cx + 9.0, cy + 8.0), (cx - 9.0, cy + 8.0)];
                mask.clear();
                mask.convex(&tri, clip);
                mask.blend_into(img, ROBOT, 1.0);
            }
        }
        draw_text(img, x + sym_w + 8, y, text, TEXT_SCALE, INK);
        x += sym_w + 8 + text_width(text, TEXT_SCALE) as i64 + gap;
    }
}

// ---------------------------------------------------------------------------------------------------------
// Raster primitives
// ---------------------------------------------------------------------------------------------------------

fn luminance(c: [u8; 3]) -> f64 {
    0.299 * c[0] as f64 + 0.587 * c[1] as f64 + 0.114 * c[2] as f64
}

fn blend(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3], a: f64) {
    if x < 0 || y < 0 || x >= img.width() as i64 || y >= img.height() as i64 || a <= 0.0 {
        return;
    }
    let a = a.min(1.0);
    let p = img.get_pixel_mut(x as u32, y as u32);
    for (v, &ck) in p.0.iter_mut().zip(&c) {
        *v = (*v as f64 * (1.0 - a) + ck as f64 * a).round() as u8;
    }
}

fn fill_rect(img: &mut RgbImage, x: i64, y: i64, w: i64, h: i64, c: [u8; 3]) {
    blend_rect(img, x, y, w, h, c, 1.0);
}

fn blend_rect(img: &mut RgbImage, x: i64, y: i64, w: i64, h: i64, c: [u8; 3], a: f64) {
    let (x0, y0) = (x.max(0), y.max(0));
    let (x1, y1) = ((x + w).min(img.width() as i64), (y + h).min(img.height() as i64));
    for yy in y0..y1 {
        for xx in x0..x1 {
            blend(img, xx, yy, c, a);
        }
    }
}

fn stroke_rect(img: &mut RgbImage, r: Rect, t: u32, c: [u8; 3]) {
    let (x, y, w, h, t) = (r.x as i64, r.y as i64, r.w as i64, r.h as i64, t as i64);
    fill_rect(img, x - t, y - t, w + 2 * t, t, c);
    fill_rect(img, x - t, y + h, w + 2 * t, t, c);
    fill_rect(img, x - t, y, t, h, c);
    fill_rect(img, x + w, y, t, h, c);
}

fn glyph(ch: char) -> [u8; 8] {
    let i = ch as u32;
    if i < 128 { font8x8::legacy::BASIC_LEGACY[i as usize] } else { font8x8::legacy::BASIC_LEGACY[b'?' as usize] }
}

/// Width in pixels of `text` at `scale` (8·scale per character).
pub fn text_width(text: &str, scale: u32) -> u32 {
    text.chars().count() as u32 * 8 * scale
}

fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: u32, c: [u8; 3]) {
    let s = scale as i64;
    for (i, ch) in text.chars().enumerate() {
        let g = glyph(ch);
        for (gy, row) in g.iter().enumerate() {
            for gx in 0..8 {
                if row >> gx & 1 == 1 {
                    fill_rect(img, x + (i as i64 * 8 + gx) * s, y + gy as i64 * s, s, s, c);
                }
            }
        }
    }
}

fn draw_text_bold(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: u32, c: [u8; 3]) {
    draw_text(img, x, y, text, scale, c);
    draw_text(img, x + 1, y, text, scale, c);
}

/// Text rotated 90° counter-clockwise (reading upward); `(x, y_bottom)` is the bottom-left corner.
fn draw_text_vertical(img: &mut RgbImage, x: i64, y_bottom: i64, text: &str, scale: u32, c: [u8; 3]) {
    let s = scale as i64;
    for (i, ch) in text.chars().enumerate() {
        let g = glyph(ch);
        for (gy, row) in g.iter().enumerate() {
            for gx in 0..8i64 {
                if row >> gx & 1 == 1 {
                    fill_rect(img, x + gy as i64 * s, y_bottom - (i as i64 * 8 + gx + 1) * s, s, s, c);
                }
            }
        }
    }
}

/// Liang–Barsky: the parameter range `[t0, t1] ⊆ [0, 1]` of segment `a → b` inside `(x0, y0, x1, y1)`.
fn clip_segment(a: (f64, f64), b: (f64, f64), bounds: (f64, f64, f64, f64)) -> Option<(f64, f64)> {
    if !(a.0.is_finite() && a.1.is_finite() && b.0.is_finite() && b.1.is_finite()) {
        return None;
    }
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, a.0 - bounds.0), (dx, bounds.2 - a.0), (-dy, a.1 - bounds.1), (dy, bounds.3 - a.1)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

/// An anti-aliasing coverage buffer over the whole figure with a dirty box, so each shape is blended once.
struct Mask {
    w: usize,
    h: usize,
    cov: Vec<f32>,
    dirty: Option<(usize, usize, usize, usize)>,
}

impl Mask {
    fn new(w: u32, h: u32) -> Self {
        Self { w: w as usize, h: h as usize, cov: vec![0.0; w as usize * h as usize], dirty: None }
    }

    fn clear(&mut self) {
        if let Some((x0, y0, x1, y1)) = self.dirty.take() {
            for y in y0..y1 {
                self.cov[y * self.w + x0..y * self.w + x1].fill(0.0);
            }
        }
    }

    /// The pixel box `[x0, x1) × [y0, y1)` of the float box, clipped to `clip` and the mask.
    fn span(&mut self, lo: (f64, f64), hi: (f64, f64), clip: Rect) -> Option<(usize, usize, usize, usize)> {
        let cx1 = ((clip.x + clip.w) as usize).min(self.w) as f64;
        let cy1 = ((clip.y + clip.h) as usize).min(self.h) as f64;
        let x0 = lo.0.floor().max(clip.x as f64);
        let y0 = lo.1.floor().max(clip.y as f64);
        let x1 = (hi.0.ceil() + 1.0).min(cx1);
        let y1 = (hi.1.ceil() + 1.0).min(cy1);
        if !(x0 < x1 && y0 < y1) {
            return None;
        }
        let b = (x0 as usize, y0 as usize, x1 as usize, y1 as usize);
        self.dirty = Some(match self.dirty {
            None => b,
            Some(d) => (d.0.min(b.0), d.1.min(b.1), d.2.max(b.2), d.3.max(b.3)),
        });
        Some(b)
    }

    fn put(&mut self, x: usize, y: usize, c: f64) {
        let v = &mut self.cov[y * self.w + x];
        *v = v.max(c as f32);
    }

    /// A segment of half-width `hw` with round caps.
    fn segment(&mut self, a: (f64, f64), b: (f64, f64), hw: f64, clip: Rect) {
        let pad = hw + 1.0;
        let lo = (a.0.min(b.0) - pad, a.1.min(b.1) - pad);
        let hi = (a.0.max(b.0) + pad, a.1.max(b.1) + pad);
        let Some((x0, y0, x1, y1)) = self.span(lo, hi, clip) else { return };
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len2 = dx * dx + dy * dy;
        for y in y0..y1 {
            for x in x0..x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let t = if len2 > 0.0 { (((px - a.0) * dx + (py - a.1) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
                let d = (px - a.0 - t * dx).hypot(py - a.1 - t * dy);
                let c = (hw + 0.5 - d).clamp(0.0, 1.0);
                if c > 0.0 {
                    self.put(x, y, c);
                }
            }
        }
    }

    /// A polyline; with `dash = Some((on, off))` only the "on" stretches (pixels of arc length) are drawn.
    fn polyline(&mut self, pts: &[(f64, f64)], hw: f64, dash: Option<(f64, f64)>, clip: Rect) {
        let mut s = 0.0f64;
        for w in pts.windows(2) {
            let (a, b) = (w[0], w[1]);
            let len = (b.0 - a.0).hypot(b.1 - a.1);
            if !len.is_finite() {
                continue;
            }
            // Clip to the (padded) clip rectangle first, so a far off-map segment costs nothing and a dash
            // loop never walks a huge length.
            let pad = hw + 1.0;
            let bounds = (
                clip.x as f64 - pad,
                clip.y as f64 - pad,
                (clip.x + clip.w) as f64 + pad,
                (clip.y + clip.h) as f64 + pad,
            );
            let Some((t0, t1)) = clip_segment(a, b, bounds) else {
                s += len;
                continue;
            };
            let p = |t: f64| (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            let (ca, cb) = (p(t0), p(t1));
            match dash {
                None => self.segment(ca, cb, hw, clip),
                Some((on, off)) => {
                    // Walk the clipped piece in its own arc length (bounded by the clip's diagonal).
                    let period = (on + off).max(1.0);
                    let base = (s + t0 * len) % period;
                    let piece = (cb.0 - ca.0).hypot(cb.1 - ca.1);
                    let q = |w: f64| {
                        let t = if piece > 0.0 { w / piece } else { 0.0 };
                        (ca.0 + (cb.0 - ca.0) * t, ca.1 + (cb.1 - ca.1) * t)
                    };
                    let mut u = 0.0;
                    while u < piece {
                        let phase = (base + u) % period;
                        let (remaining, drawing) = if phase < on { (on - phase, true) } else { (period - phase, false) };
                        let v = (u + remaining.max(1e-3)).min(piece);
                        if drawing {
                            self.segment(q(u), q(v), hw, clip);
                        }
                        u = v;
                    }
                }
            }
            s += len;
        }
    }

    fn disc(&mut self, cx: f64, cy: f64, r: f64, clip: Rect) {
        if !(cx.is_finite() && cy.is_finite() && r.is_finite()) {
            return;
        }
        if r <= 0.0 {
            return;
        }
        let Some((x0, y0, x1, y1)) = self.span((cx - r - 1.0, cy - r - 1.0), (cx + r + 1.0, cy + r + 1.0), clip)
        else {
            return;
        };
        for y in y0..y1 {
            for x in x0..x1 {
                let d = (x as f64 + 0.5 - cx).hypot(y as f64 + 0.5 - cy);
                let c = (r + 0.5 - d).clamp(0.0, 1.0);
                if c > 0.0 {
                    self.put(x, y, c);
                }
            }
        }
    }

    /// A convex polygon (either winding).
    fn convex(&mut self, poly: &[(f64, f64)], clip: Rect) {
        if poly.len() < 3 {
            return;
        }
        let lo = poly.iter().fold((f64::INFINITY, f64::INFINITY), |m, p| (m.0.min(p.0), m.1.min(p.1)));
        let hi = poly.iter().fold((f64::NEG_INFINITY, f64::NEG_INFINITY), |m, p| (m.0.max(p.0), m.1.max(p.1)));
        let Some((x0, y0, x1, y1)) = self.span((lo.0 - 1.0, lo.1 - 1.0), (hi.0 + 1.0, hi.1 + 1.0), clip) else {
            return;
        };
        let area: f64 = (0..poly.len())
            .map(|i| {
                let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                a.0 * b.1 - b.0 * a.1
            })
            .sum();
        let sign = if area >= 0.0 { 1.0 } else { -1.0 };
        for y in y0..y1 {
            for x in x0..x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let mut inside = f64::INFINITY;
                for i in 0..poly.len() {
                    let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                    let (ex, ey) = (b.0 - a.0, b.1 - a.1);
                    let len = ex.hypot(ey);
                    if len == 0.0 {
                        continue;
                    }
                    // Signed distance to the edge line, positive inside.
                    let d = sign * (ex * (py - a.1) - ey * (px - a.0)) / len;
                    inside = inside.min(d);
                }
                let c = (inside + 0.5).clamp(0.0, 1.0);
                if c > 0.0 {
                    self.put(x, y, c);
                }
            }
        }
    }

    fn blend_into(&self, img: &mut RgbImage, c: [u8; 3], alpha: f64) {
        let Some((x0, y0, x1, y1)) = self.dirty else { return };
        for y in y0..y1 {
            for x in x0..x1 {
                let a = self.cov[y * self.w + x] as f64 * alpha;
                if a > 0.0 {
                    blend(img, x as i64, y as i64, c, a);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vega_geometry::{Grid, GridSpec};

    fn maps() -> (ClassGrid, Esdf) {
        let spec = GridSpec { nx: 40, ny: 40, resolution: 0.25, origin_x: 0.0, origin_y: -5.0 };
        let mut classes = Grid::filled(spec, CellClass::Free as u8);
        let mut esdf = Grid::filled(spec, 0.0f32);
        for ix in 0..spec.nx {
            for iy in 0..spec.ny {
                let [x, y] = spec.cell_centre(ix, iy);
                let d = (x - 5.0).hypot(y - 2.0) - 1.0;
                let i = spec.index(ix, iy);
                esdf.data[i] = d;
                if d < 0.0 {
                    classes.data[i] = CellClass::Occupied as u8;
                }
            }
        }
        (classes, esdf)
    }

    fn input<'a>(rgb: &'a [u8], classes: &'a ClassGrid, esdf: &'a Esdf, goals: &'a [RenderGoal<'a>]) -> RenderInput<'a> {
        RenderInput { rgb, width: 64, height: 48, classes, esdf, goals, dropped: &[], title: Some("test") }
    }

    #[test]
    fn figure_size_and_trajectory_pixels() {
        let rgb = vec![128u8; 64 * 48 * 3];
        let (classes, esdf) = maps();
        let path: Vec<[f32; 2]> = (0..=100).map(|i| [i as f32 * 0.06, -2.0 + i as f32 * 0.01]).collect();
        let goal = |path: &'static [[f32; 2]]| RenderGoal {
            index: 2,
            kind: GoalKind::FreeSpace,
            label: None,
            bbox: None,
            waypoint: [6.0, -1.0],
            path,
            reached: true,
            collision: false,
        };
        let path: &'static [[f32; 2]] = Box::leak(path.into_boxed_slice());
        let with = [goal(path)];
        let without = [goal(&[])];
        let a = render_figure(&input(&rgb, &classes, &esdf, &with));
        let b = render_figure(&input(&rgb, &classes, &esdf, &without));
        let layout = figure_layout(&input(&rgb, &classes, &esdf, &with));
        assert_eq!((a.width(), a.height()), (layout.width, layout.height));
        assert!(a.width() >= 1600, "{}", a.width());
        // The middle of the path carries the goal's colour in the ESDF panel and differs without the path.
        let (px, py) = layout.to_px(layout.esdf, 3.0, -1.5);
        let p = a.get_pixel(px as u32, py as u32).0;
        assert_eq!(p, goal_colour(2), "{p:?}");
        assert_ne!(b.get_pixel(px as u32, py as u32).0, p);
        // The BEV panel shows the obstacle black and free space white.
        let (ox, oy) = layout.to_px(layout.bev, 5.0, 2.0);
        assert_eq!(a.get_pixel(ox as u32, oy as u32).0, BLACK);
        let (fx, fy) = layout.to_px(layout.bev, 8.0, -3.0);
        assert_eq!(a.get_pixel(fx as u32, fy as u32).0, WHITE);
        // The ESDF panel is warmer (redder) far from the obstacle than next to it.
        let (nx, ny) = layout.to_px(layout.esdf, 5.0, 3.1);
        let (wx, wy) = layout.to_px(layout.esdf, 9.5, -4.5);
        let near = a.get_pixel(nx as u32, ny as u32).0;
        let far = a.get_pixel(wx as u32, wy as u32).0;
        assert!(far[0] > near[0] && near[2] > far[2], "near {near:?} far {far:?}");
    }

    #[test]
    fn bad_input_renders_placeholders_without_panicking() {
        let (classes, esdf) = maps();
        let mut broken = esdf.clone();
        broken.data.truncate(3);
        let nan_path = [[f32::NAN, 0.0], [1e30, -1e30], [2.0, 0.0], [-3e38, 3e38], [1.0, 1.0]];
        let goals = [RenderGoal {
            index: 0,
            kind: GoalKind::Object,
            label: Some("héllo"),
            bbox: Some([f32::NAN, 0.0, 1e9, 1e9]),
            waypoint: [f32::INFINITY, 0.0],
            path: &nan_path,
            reached: false,
            collision: true,
        }];
        let img = render_figure(&RenderInput {
            rgb: &[1, 2, 3],
            width: 64,
            height: 48,
            classes: &classes,
            esdf: &broken,
            goals: &goals,
            dropped: &[("x", [0.0, 0.0, 10.0, 10.0])],
            title: None,
        });
        assert!(img.width() >= 1600);
        let img = render_figure(&input(&vec![0u8; 64 * 48 * 3], &classes, &esdf, &goals));
        assert!(img.width() >= 1600);
    }

    #[test]
    fn colour_map_is_monotone_in_warmth() {
        let (vmin, vmax) = (-1.0, 3.0);
        assert!(esdf_t(-1.0, vmin, vmax) < esdf_t(-0.1, vmin, vmax));
        assert!(esdf_t(-0.1, vmin, vmax) < esdf_t(0.0, vmin, vmax));
        assert!(esdf_t(0.5, vmin, vmax) < esdf_t(3.0, vmin, vmax));
        assert_eq!(esdf_t(10.0, vmin, vmax), 1.0);
        let dark = esdf_colour(esdf_t(-1.0, vmin, vmax));
        let hot = esdf_colour(1.0);
        assert!(luminance(dark) < 60.0 && hot[0] > 100 && hot[2] < 60, "{dark:?} {hot:?}");
    }
}
