//! The planner's picture: the elevation map as a shaded colour image, the candidate
//! trajectories coloured by cost, the chosen and driven paths, a global path, start and goal;
//! under the map a panel with a legend of what is drawn, a scale bar in metres, the height colour
//! bar and an optional title, its text in a tiny built-in bitmap font (no font crate or file).

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::error::{Error, Result};
use crate::world::pose::Pose;
use crate::world::terrain::ElevationMap;

mod font;
mod panel;

/// What to draw.
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    /// The terrain.
    pub map: &'a ElevationMap,
    /// Candidate trajectories `[K, N]` of one cycle, their horizon `N` and costs `[K]`.
    pub candidates: Option<(&'a [Pose], usize, &'a [f32])>,
    /// The path driven so far.
    pub driven: &'a [Pose],
    /// The pose the last cycle planned from (where candidates and the chosen path begin).
    pub from: Pose,
    /// The chosen (nominal) trajectory of the last cycle: the predicted path.
    pub chosen: &'a [Pose],
    /// A global path's waypoints, if one was planned.
    pub waypoints: &'a [[f32; 2]],
    /// Where the robot started.
    pub start: Pose,
    /// The goal.
    pub goal: [f32; 2],
    /// A short title drawn last in the panel under the map, e.g. how the run ended (`"goal"`,
    /// `"rollover"`); its first [`MAX_TITLE_CHARS`] characters are drawn.
    pub title: Option<&'a str>,
}

/// The most characters of [`Scene::title`] drawn (the panel's height is reserved for this many).
pub const MAX_TITLE_CHARS: usize = 20;

/// Colour stops of the elevation ramp, low to high: deep green, green, sand, brown, snow.
const RAMP: [(f32, [f32; 3]); 5] = [
    (0.0, [34.0, 70.0, 62.0]),
    (0.25, [74.0, 128.0, 78.0]),
    (0.5, [186.0, 170.0, 112.0]),
    (0.75, [140.0, 98.0, 64.0]),
    (1.0, [242.0, 240.0, 232.0]),
];

fn ramp(t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0);
    let i = RAMP
        .iter()
        .rposition(|s| s.0 <= t)
        .unwrap_or(0)
        .min(RAMP.len() - 2);
    let (a, b) = (RAMP[i], RAMP[i + 1]);
    let f = (t - a.0) / (b.0 - a.0);
    std::array::from_fn(|c| a.1[c] + (b.1[c] - a.1[c]) * f)
}

/// The colour of a height at `t` in `[0, 1]` of the colour range, lit by `shade` (1: unshaded):
/// the one function behind the map and its colour bar.
fn elevation_colour(t: f32, shade: f32) -> [u8; 3] {
    let c = ramp(t);
    std::array::from_fn(|i| (c[i] * shade).clamp(0.0, 255.0) as u8)
}

/// Green (cheapest) through yellow to red (most expensive) for a rank in `[0, 1]`.
fn cost_colour(rank: f32) -> [f32; 3] {
    let r = rank.clamp(0.0, 1.0);
    if r < 0.5 {
        [510.0 * r, 200.0, 40.0]
    } else {
        [255.0, 200.0 * (2.0 - 2.0 * r), 40.0]
    }
}

/// The dark outline under the driven and predicted paths and the start and goal markers.
const OUTLINE: [f32; 3] = [20.0, 20.0, 20.0];
/// The driven path's colour.
const DRIVEN: [f32; 3] = [0.0, 230.0, 255.0];
/// The predicted (chosen) path's colour.
const PREDICTED: [f32; 3] = [255.0, 255.0, 255.0];
/// The global path's colour.
const GLOBAL: [f32; 3] = [60.0, 140.0, 255.0];
/// The start marker's colour.
const START: [f32; 3] = [40.0, 220.0, 60.0];
/// The goal marker's colour.
const GOAL: [f32; 3] = [235.0, 40.0, 40.0];

/// A canvas over the map's extent (world coordinates) and the picture's pixels.
struct Canvas {
    img: RgbImage,
    x0: f32,
    y1: f32,
    px_per_m: f32,
    /// Rows from here down are not drawn on (the map's drawing stays out of the panel).
    bottom: u32,
}

impl Canvas {
    fn pixel(&self, x: f32, y: f32) -> (f32, f32) {
        ((x - self.x0) * self.px_per_m, (self.y1 - y) * self.px_per_m)
    }

    fn blend(&mut self, px: i64, py: i64, c: [f32; 3], alpha: f32) {
        if px < 0 || py < 0 || px >= self.img.width() as i64 || py >= self.bottom as i64 {
            return;
        }
        let p = self.img.get_pixel_mut(px as u32, py as u32);
        for (v, c) in p.0.iter_mut().zip(c) {
            *v = (*v as f32 * (1.0 - alpha) + c * alpha).round() as u8;
        }
    }

    /// A `w`×`h` pixel rectangle, opaque.
    fn fill(&mut self, x: i64, y: i64, w: i64, h: i64, c: [f32; 3]) {
        for py in y..y + h {
            for px in x..x + w {
                self.blend(px, py, c, 1.0);
            }
        }
    }

    fn dot(&mut self, cx: f32, cy: f32, radius: f32, c: [f32; 3], alpha: f32) {
        let r = radius.ceil() as i64;
        for dy in -r..=r {
            for dx in -r..=r {
                if (dx * dx + dy * dy) as f32 <= radius * radius {
                    self.blend(cx.round() as i64 + dx, cy.round() as i64 + dy, c, alpha);
                }
            }
        }
    }

    /// A marker (start or goal): a dot of `c` with a dark outline, centred on pixel `(cx, cy)`.
    fn marker(&mut self, cx: f32, cy: f32, c: [f32; 3]) {
        self.dot(cx, cy, 7.0, OUTLINE, 1.0);
        self.dot(cx, cy, 5.0, c, 1.0);
    }

    /// A line between pixels, `width` pixels wide.
    fn line_px(&mut self, pa: (f32, f32), pb: (f32, f32), width: f32, c: [f32; 3], alpha: f32) {
        let steps = (pb.0 - pa.0)
            .abs()
            .max((pb.1 - pa.1).abs())
            .ceil()
            .clamp(1.0, 1e5) as usize;
        for s in 0..=steps {
            let f = s as f32 / steps as f32;
            let (x, y) = (pa.0 + (pb.0 - pa.0) * f, pa.1 + (pb.1 - pa.1) * f);
            if width <= 1.0 {
                self.blend(x.round() as i64, y.round() as i64, c, alpha);
            } else {
                self.dot(x, y, width / 2.0, c, alpha);
            }
        }
    }

    /// A line between world points, `width` pixels wide.
    fn line(&mut self, a: (f32, f32), b: (f32, f32), width: f32, c: [f32; 3], alpha: f32) {
        let (pa, pb) = (self.pixel(a.0, a.1), self.pixel(b.0, b.1));
        self.line_px(pa, pb, width, c, alpha);
    }

    fn path(&mut self, from: Option<&Pose>, poses: &[Pose], width: f32, c: [f32; 3], alpha: f32) {
        let mut prev = from.copied();
        for p in poses.iter().filter(|p| p.x.is_finite() && p.y.is_finite()) {
            if let Some(q) = prev {
                self.line((q.x, q.y), (p.x, p.y), width, c, alpha);
            }
            prev = Some(*p);
        }
    }

    /// A path drawn `c` on its dark outline (the driven and predicted paths).
    fn outlined_path(&mut self, from: Option<&Pose>, poses: &[Pose], c: [f32; 3]) {
        self.path(from, poses, 4.0, OUTLINE, 1.0);
        self.path(from, poses, 2.0, c, 1.0);
    }
}

/// Grey of the margin drawn around the map (trajectories that leave the map stay visible).
const MARGIN_GREY: [u8; 3] = [72, 72, 72];

/// The 1st and 99th percentile of the known heights: the colour ramp's ends, so a few spikes
/// do not wash out the rest.
fn robust_range(map: &ElevationMap) -> (f32, f32) {
    let mut h: Vec<f32> = map
        .heights()
        .iter()
        .copied()
        .filter(|v| !v.is_nan())
        .collect();
    h.sort_by(f32::total_cmp);
    let at = |q: f64| h[((h.len() - 1) as f64 * q).round() as usize];
    let (lo, hi) = (at(0.01), at(0.99));
    if hi > lo {
        (lo, hi)
    } else {
        map.height_range()
    }
}

/// The largest picture side [`render`] draws, in pixels. 16384 px (805 MB of RGB at that size
/// squared) is far more than any screen or print shows; a larger request is a typo that would
/// take gigabytes and minutes to draw.
pub const MAX_PICTURE_SIDE: u32 = 16384;
/// The narrowest picture drawn (px); a narrower width is refused, not widened.
pub const MIN_PICTURE_WIDTH: u32 = 16;

/// Where the map and the panel lie in a picture.
struct Frame {
    width: u32,
    /// Rows of the map with its margin; the panel is below.
    map_height: u32,
    height: u32,
    /// West edge and north edge of the picture (m).
    x0: f32,
    y1: f32,
    px_per_m: f32,
}

impl Frame {
    /// The frame of `map` drawn `width` pixels wide, checked as [`picture_size`] says.
    fn new(map: &ElevationMap, width: u32) -> Result<Self> {
        let [bx0, by0, bx1, by1] = map.bounds();
        let margin = 0.08 * (bx1 - bx0).max(by1 - by0);
        let (x0, y0, x1, y1) = (bx0 - margin, by0 - margin, bx1 + margin, by1 + margin);
        if width < MIN_PICTURE_WIDTH {
            return Err(Error::input(
                "width",
                format!("{width} px is narrower than the {MIN_PICTURE_WIDTH} px a picture needs"),
            ));
        }
        let px_per_m = width as f32 / (x1 - x0);
        let map_height = ((y1 - y0) * px_per_m).round().max(1.0);
        let height = map_height + panel::height(map, width, px_per_m) as f32;
        if width > MAX_PICTURE_SIDE || height > MAX_PICTURE_SIDE as f32 {
            return Err(Error::input(
                "width",
                format!(
                    "a picture {width} px wide is {height} px high on this map: more than the \
                     {MAX_PICTURE_SIDE} px a side that is drawn"
                ),
            ));
        }
        let height = height as u32;
        // The picture, its PNG encoding (at most about as large) and the sorted heights.
        let bytes = crate::budget::product(&[width as usize, height as usize, 3, 2])
            .saturating_add(crate::budget::product(&[map.heights().len(), 4]));
        crate::budget::check("width", &format!("a {width}×{height} picture"), bytes)?;
        Ok(Self {
            width,
            map_height: map_height as u32,
            height,
            x0,
            y1,
            px_per_m,
        })
    }
}

/// The `(width, height)` in pixels of [`render`]'s picture of `map` asked `width` pixels wide:
/// at least 16 wide, the map's height following its aspect ratio with its margin, and the panel
/// (legend, scale bar, colour bar) below it. A side over [`MAX_PICTURE_SIDE`] or a picture over
/// the memory budget ([`crate::budget`]) is an error naming `width` (check it before planning,
/// not after). The size does not depend on the scene: the panel is as high as the most it can
/// hold at this width needs.
pub fn picture_size(map: &ElevationMap, width: u32) -> Result<(u32, u32)> {
    let f = Frame::new(map, width)?;
    Ok((f.width, f.height))
}

/// Renders the scene `width` pixels wide (sized by [`picture_size`], whose errors it returns):
/// the map with a margin of 8 % of its larger side around it, and under it the panel with the
/// title, the legend of the elements present, a scale bar in metres and the height colour bar.
pub fn render(scene: &Scene<'_>, width: u32) -> Result<RgbImage> {
    let map = scene.map;
    let f = Frame::new(map, width)?;
    let (lo, hi) = robust_range(map);
    let span = (hi - lo).max(1e-6);
    let mut img = RgbImage::new(f.width, f.height);
    let res = map.resolution();
    for (px, py, out) in img.enumerate_pixels_mut() {
        if py >= f.map_height {
            *out = Rgb(panel::BACKGROUND);
            continue;
        }
        let x = f.x0 + (px as f32 + 0.5) / f.px_per_m;
        let y = f.y1 - (py as f32 + 0.5) / f.px_per_m;
        let h = map.height_at(x, y, f32::NAN);
        if !map.contains(x, y) || h.is_nan() {
            *out = Rgb(MARGIN_GREY);
            continue;
        }
        // Hillshade, light from the north-west, half strength so the colours stay readable.
        let gx = (map.height_at(x + res, y, h) - map.height_at(x - res, y, h)) / (2.0 * res);
        let gy = (map.height_at(x, y + res, h) - map.height_at(x, y - res, h)) / (2.0 * res);
        let lambert = (gx * 0.7 - gy * 0.7 + 1.0) / (gx * gx + gy * gy + 1.0).sqrt();
        let shade = 0.5 + 0.5 * lambert.clamp(0.2, 1.4);
        *out = Rgb(elevation_colour((h - lo) / span, shade));
    }
    let mut canvas = Canvas {
        img,
        x0: f.x0,
        y1: f.y1,
        px_per_m: f.px_per_m,
        bottom: f.map_height,
    };
    if let Some((poses, n, costs)) = scene.candidates
        && n > 0
    {
        let mut order: Vec<usize> = (0..costs.len()).collect();
        order.sort_by(|&a, &b| costs[b].total_cmp(&costs[a]));
        let k = order.len().max(2) as f32;
        for (rank, &i) in order.iter().enumerate() {
            let c = cost_colour(1.0 - rank as f32 / (k - 1.0));
            let traj = &poses[i * n..((i + 1) * n).min(poses.len())];
            canvas.path(Some(&scene.from), traj, 1.0, c, 0.35);
        }
    }
    for w in scene.waypoints.windows(2) {
        canvas.line((w[0][0], w[0][1]), (w[1][0], w[1][1]), 2.0, GLOBAL, 0.9);
    }
    canvas.outlined_path(None, scene.driven, DRIVEN);
    canvas.outlined_path(Some(&scene.from), scene.chosen, PREDICTED);
    let (sx, sy) = canvas.pixel(scene.start.x, scene.start.y);
    canvas.marker(sx, sy, START);
    let (gx, gy) = canvas.pixel(scene.goal[0], scene.goal[1]);
    canvas.marker(gx, gy, GOAL);
    canvas.bottom = f.height;
    panel::draw(&mut canvas, scene, f.map_height, (lo, hi));
    Ok(canvas.img)
}

/// Writes the picture as a PNG, atomically ([`crate::files::write_atomic`]): encoded in memory,
/// then written to a temporary file beside `path` and renamed into place.
pub fn save_png(img: &RgbImage, path: &Path) -> Result<()> {
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| Error::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other(e.to_string()),
        })?;
    crate::files::write_atomic(path, &png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_terrain_paths_start_and_goal_where_they_are() {
        let map = ElevationMap::flat(0.01, [0.0, 0.0], 101, 201, 0.0).unwrap();
        let driven: Vec<Pose> = (0..=8)
            .map(|i| Pose::planar(0.2 + 0.1 * i as f32, 0.5, 0.0, 0.0))
            .collect();
        let scene = Scene {
            map: &map,
            candidates: None,
            driven: &driven,
            from: driven[8],
            chosen: &[Pose::planar(1.0, 0.9, 0.0, 1.57)],
            waypoints: &[],
            start: driven[0],
            goal: [1.8, 0.5],
            title: None,
        };
        let img = render(&scene, 464).unwrap();
        // 2 m plus 0.16 m of margin each side at 200 px/m; y = 0.5 m is row 132. The panel is
        // under the map.
        let f = Frame::new(&map, 464).unwrap();
        assert_eq!((f.width, f.map_height), (464, 264));
        assert!(f.height > f.map_height);
        assert_eq!(img.dimensions(), (f.width, f.height));
        assert_eq!(img.get_pixel(10, 270).0, panel::BACKGROUND, "panel");
        let px = |x: f32, y: f32| {
            img.get_pixel(((x + 0.16) * 200.0) as u32, ((1.16 - y) * 200.0) as u32)
                .0
        };
        assert_eq!(px(-0.1, 0.5), MARGIN_GREY, "margin");
        assert_eq!(px(0.6, 0.5), [0, 230, 255], "driven path");
        assert_eq!(px(1.0, 0.7), [255, 255, 255], "chosen path");
        assert_eq!(px(0.2, 0.5), [40, 220, 60], "start");
        assert_eq!(px(1.8, 0.5), [235, 40, 40], "goal");
        // Flat ground: the lowest colour of the ramp, unshaded.
        assert_eq!(px(0.5, 0.2), [34, 70, 62], "terrain");
    }

    #[test]
    fn oversized_pictures_are_errors_naming_the_width() {
        // A tall, narrow map: 3.3 m wide and 23.2 m high with its margins.
        let map = ElevationMap::flat(0.01, [0.0, 0.0], 2001, 11, 0.0).unwrap();
        let scene = Scene {
            map: &map,
            candidates: None,
            driven: &[],
            from: Pose::default(),
            chosen: &[],
            waypoints: &[],
            start: Pose::default(),
            goal: [0.05, 0.1],
            title: None,
        };
        let e = render(&scene, MAX_PICTURE_SIDE + 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("width") && e.contains("16385 px wide"), "{e}");
        // Under the cap in width, over it in height.
        let e = picture_size(&map, 3000).unwrap_err().to_string();
        assert!(e.contains("width") && e.contains("3000 px wide"), "{e}");
        // The panel counts: 2330 px wide, the map alone is 16381 px high.
        let e = picture_size(&map, 2330).unwrap_err().to_string();
        assert!(e.contains("2330 px wide"), "{e}");
        let (w, h) = picture_size(&map, 300).unwrap();
        assert_eq!(Frame::new(&map, 300).unwrap().map_height, 2109);
        assert_eq!(w, 300);
        assert!(h > 2109, "{h}");
        let img = render(&scene, 300).unwrap();
        assert_eq!((img.width(), img.height()), (w, h));
    }
}
