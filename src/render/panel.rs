//! The panel under the map: the scene's title, a legend of the elements drawn, a scale bar in
//! metres and the height colour bar, as items flowing left to right in rows (wrapping on narrow
//! pictures), their text in the built-in [`super::font`].

use super::{
    Canvas, DRIVEN, ElevationMap, GLOBAL, GOAL, MAX_TITLE_CHARS, OUTLINE, PREDICTED, START, Scene,
    cost_colour, elevation_colour, font,
};

/// The panel's background, darker than the map's margin.
pub(super) const BACKGROUND: [u8; 3] = [32, 32, 32];
/// Labels and the scale bar.
const TEXT: [f32; 3] = [230.0, 230.0, 230.0];
/// The colour bar's frame (it sets off the bar's dark end from the background).
const FRAME: [f32; 3] = [150.0, 150.0, 150.0];
/// The title.
const TITLE: [f32; 3] = [255.0, 225.0, 120.0];
/// The candidates' legend entry reads "candidates best ▬ worst" around the cost ramp.
const CANDIDATES: &str = "candidates best";
/// See [`CANDIDATES`].
const WORST: &str = "worst";

/// Sizes in pixels of the panel's parts: text scaled `s` times, 2× at the default 900 px width.
#[derive(Debug, Clone, Copy)]
struct Metrics {
    s: u32,
}

impl Metrics {
    fn new(width: u32) -> Self {
        Self {
            s: (width / 450).clamp(1, 8),
        }
    }

    fn text_width(self, text: &str) -> u32 {
        (text.chars().count() as u32 * font::ADVANCE).saturating_sub(1) * self.s
    }

    /// Height of a row: a line of text or a marker (15 px across).
    fn row(self) -> u32 {
        (font::HEIGHT * self.s).max(15)
    }

    /// Around the panel and between its rows.
    fn pad(self) -> u32 {
        4 * self.s
    }

    /// Between items of a row.
    fn gap(self) -> u32 {
        6 * self.s
    }

    /// Between the parts of an item (a swatch and its label).
    fn space(self) -> u32 {
        2 * self.s
    }

    /// Between a bar and its labels.
    fn bar_space(self) -> u32 {
        3 * self.s
    }

    fn swatch(self) -> u32 {
        (10 * self.s).max(16)
    }

    fn cost_ramp(self) -> u32 {
        20 * self.s
    }

    fn colour_bar(self) -> u32 {
        50 * self.s
    }
}

/// A legend entry drawn as a line or marker sample.
#[derive(Debug, Clone, Copy)]
enum Mark {
    Driven,
    Predicted,
    Global,
    Start,
    Goal,
}

impl Mark {
    fn label(self) -> &'static str {
        match self {
            Mark::Driven => "driven",
            Mark::Predicted => "predicted",
            Mark::Global => "global path",
            Mark::Start => "start",
            Mark::Goal => "goal",
        }
    }
}

/// One thing in the panel.
#[derive(Debug, Clone)]
enum Item {
    Title(String),
    Entry(Mark),
    /// The candidates' cost ramp, best to worst.
    Candidates,
    /// A bar `px` long and its length in metres.
    ScaleBar {
        px: u32,
        label: String,
    },
    /// The elevation ramp between its lowest and highest height's labels.
    ColourBar {
        lo: String,
        hi: String,
    },
}

impl Item {
    fn width(&self, m: Metrics) -> u32 {
        match self {
            Item::Title(t) => m.text_width(t),
            Item::Entry(mark) => m.swatch() + m.space() + m.text_width(mark.label()),
            Item::Candidates => {
                m.text_width(CANDIDATES) + m.cost_ramp() + m.text_width(WORST) + 2 * m.space()
            }
            Item::ScaleBar { px, label } => px
                .saturating_add(m.bar_space())
                .saturating_add(m.text_width(label)),
            Item::ColourBar { lo, hi } => {
                m.text_width(lo) + m.colour_bar() + m.text_width(hi) + 2 * m.bar_space()
            }
        }
    }

    /// Draws the item with its row's top-left corner at pixel `(x, y)`.
    fn draw(&self, c: &mut Canvas, x: i64, y: i64, m: Metrics) {
        let s = m.s as i64;
        let cy = y + m.row() as i64 / 2;
        let space = m.space() as i64;
        match self {
            Item::Title(t) => text(c, x, y, t, TITLE, m),
            Item::Entry(mark) => {
                let sw = m.swatch() as i64;
                let (a, b) = ((x + 2) as f32, (x + sw - 3) as f32);
                let (a, b) = ((a, cy as f32), (b, cy as f32));
                match mark {
                    Mark::Driven | Mark::Predicted => {
                        let colour = if let Mark::Driven = mark {
                            DRIVEN
                        } else {
                            PREDICTED
                        };
                        c.line_px(a, b, 4.0, OUTLINE, 1.0);
                        c.line_px(a, b, 2.0, colour, 1.0);
                    }
                    Mark::Global => c.line_px(a, b, 2.0, GLOBAL, 1.0),
                    Mark::Start | Mark::Goal => {
                        let colour = if let Mark::Start = mark { START } else { GOAL };
                        c.marker((x + sw / 2) as f32, cy as f32, colour);
                    }
                }
                text(c, x + sw + space, y, mark.label(), TEXT, m);
            }
            Item::Candidates => {
                text(c, x, y, CANDIDATES, TEXT, m);
                let x = x + (m.text_width(CANDIDATES) + m.space()) as i64;
                let n = m.cost_ramp() as i64;
                for i in 0..n {
                    let colour = cost_colour(i as f32 / (n - 1) as f32);
                    c.fill(x + i, cy - s, 1, 2 * s + 1, colour);
                }
                text(c, x + n + space, y, WORST, TEXT, m);
            }
            Item::ScaleBar { px, label } => {
                let px = *px as i64;
                c.fill(x, cy - s / 2, px, s.max(2), TEXT);
                for end in [x, x + px - s] {
                    c.fill(end, cy - 3 * s, s, 6 * s, TEXT);
                }
                text(c, x + px + m.bar_space() as i64, y, label, TEXT, m);
            }
            Item::ColourBar { lo, hi } => {
                text(c, x, y, lo, TEXT, m);
                let x = x + (m.text_width(lo) + m.bar_space()) as i64;
                let (n, h) = (m.colour_bar() as i64, (font::HEIGHT * m.s) as i64);
                let top = y + (m.row() as i64 - h) / 2;
                c.fill(x - 1, top - 1, n + 2, h + 2, FRAME);
                for i in 0..n {
                    let colour = elevation_colour(i as f32 / (n - 1) as f32, 1.0);
                    c.fill(x + i, top, 1, h, colour.map(f32::from));
                }
                text(c, x + n + m.bar_space() as i64, y, hi, TEXT, m);
            }
        }
    }
}

/// `text` with its row's top-left corner at pixel `(x, y)`; a character without a glyph is
/// drawn as a box.
fn text(c: &mut Canvas, x: i64, y: i64, text: &str, colour: [f32; 3], m: Metrics) {
    let s = m.s as i64;
    let top = y + (m.row() - font::HEIGHT * m.s) as i64 / 2;
    for (i, ch) in text.chars().enumerate() {
        let rows = font::glyph(ch).unwrap_or(font::BOX);
        let left = x + i as i64 * (font::ADVANCE * m.s) as i64;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..font::WIDTH {
                if bits & (1 << (font::WIDTH - 1 - col)) != 0 {
                    c.fill(left + col as i64 * s, top + r as i64 * s, s, s, colour);
                }
            }
        }
    }
}

/// A round length (1, 2 or 5 × 10^k m) near a fifth of `map_width` metres, and its label.
fn scale_length(map_width: f32) -> (f64, String) {
    let target = f64::from(map_width) / 5.0;
    if !(target.is_finite() && target > 0.0) {
        return (1.0, "1 m".into());
    }
    let k = target.log10().floor() as i32;
    let (mantissa, k) = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| (m, k))
        .min_by(|a, b| {
            let err = |(m, k): (f64, i32)| (m * 10f64.powi(k) / target).ln().abs();
            err(*a).total_cmp(&err(*b))
        })
        .map(|(m, k)| if m == 10.0 { (1.0, k + 1) } else { (m, k) })
        .unwrap_or((1.0, 0));
    let metres = mantissa * 10f64.powi(k);
    let decimals = (-k).max(0) as usize;
    (metres, format!("{metres:.decimals$} m"))
}

/// A height's label, to the centimetre.
fn height_label(h: f32) -> String {
    // No "-0.00 m".
    let h = if h.abs() < 0.005 { 0.0 } else { h };
    format!("{h:.2} m")
}

/// The colour bar from height `lo` to `hi` (m).
fn colour_bar(lo: f32, hi: f32) -> Item {
    Item::ColourBar {
        lo: format!("height {}", height_label(lo)),
        hi: height_label(hi),
    }
}

/// What the panel shows, in order.
struct Contents<'a> {
    title: Option<&'a str>,
    driven: bool,
    predicted: bool,
    candidates: bool,
    global: bool,
    scale_bar: Item,
    colour_bar: Item,
}

impl Contents<'_> {
    fn items(self) -> Vec<Item> {
        let title = self
            .title
            .map(|t| t.trim().chars().take(MAX_TITLE_CHARS).collect::<String>())
            .filter(|t| !t.is_empty())
            .map(Item::Title);
        // The legend, then the bars and the title: at the default width, one row each.
        let entries = [
            (self.driven, Item::Entry(Mark::Driven)),
            (self.predicted, Item::Entry(Mark::Predicted)),
            (self.candidates, Item::Candidates),
            (self.global, Item::Entry(Mark::Global)),
            (true, Item::Entry(Mark::Start)),
            (true, Item::Entry(Mark::Goal)),
        ];
        entries
            .into_iter()
            .filter(|e| e.0)
            .map(|e| e.1)
            .chain([self.scale_bar, self.colour_bar])
            .chain(title)
            .collect()
    }
}

/// The scale bar of a map `map_width` metres wide drawn at `px_per_m`.
fn scale_bar(map_width: f32, px_per_m: f32) -> Item {
    let (metres, label) = scale_length(map_width);
    let px = (metres * f64::from(px_per_m)).round().max(1.0) as u32;
    Item::ScaleBar { px, label }
}

/// Where each item goes, `(x, row)`, flowing left to right and wrapping; and the rows used.
/// Greedy, so that shorter or fewer items (in the same order) never take more rows.
fn layout(items: &[Item], width: u32, m: Metrics) -> (Vec<(u32, u32)>, u32) {
    let avail = width.saturating_sub(2 * m.pad());
    let (mut x, mut row) = (0, 0);
    let mut at = Vec::with_capacity(items.len());
    for item in items {
        let w = item.width(m);
        if x > 0 && x + w > avail {
            (x, row) = (0, row + 1);
        }
        at.push((m.pad() + x, row));
        x += w + m.gap();
    }
    (at, row + 1)
}

fn rows_height(rows: u32, m: Metrics) -> u32 {
    m.pad() + rows * (m.row() + m.pad())
}

/// The panel's height under a picture of `map` `width` pixels wide at `px_per_m`: what the most
/// it can show takes (every legend entry, a title of [`MAX_TITLE_CHARS`], height labels as long
/// as the map's heights can give), so that the picture's size does not depend on the scene.
pub(super) fn height(map: &ElevationMap, width: u32, px_per_m: f32) -> u32 {
    let m = Metrics::new(width);
    let [bx0, _, bx1, _] = map.bounds();
    // The colour bar's ends lie within the map's heights: no longer a label than the largest
    // magnitude's, with a sign.
    let (min, max) = map.height_range();
    let longest = -min.abs().max(max.abs());
    let most = Contents {
        title: Some(&"M".repeat(MAX_TITLE_CHARS)),
        driven: true,
        predicted: true,
        candidates: true,
        global: true,
        scale_bar: scale_bar(bx1 - bx0, px_per_m),
        colour_bar: colour_bar(longest, longest),
    };
    rows_height(layout(&most.items(), width, m).1, m)
}

/// Draws the panel of `scene` from row `top` down (the canvas must let it draw there), with the
/// colour bar from height `lo` to `hi` (m).
pub(super) fn draw(c: &mut Canvas, scene: &Scene<'_>, top: u32, (lo, hi): (f32, f32)) {
    let m = Metrics::new(c.img.width());
    let [bx0, _, bx1, _] = scene.map.bounds();
    let finite = |p: &&crate::world::pose::Pose| p.x.is_finite() && p.y.is_finite();
    let contents = Contents {
        title: scene.title,
        driven: scene.driven.iter().filter(finite).count() >= 2,
        predicted: scene.chosen.iter().any(|p| finite(&p)),
        candidates: scene
            .candidates
            .is_some_and(|(poses, n, costs)| n > 0 && !poses.is_empty() && !costs.is_empty()),
        global: scene.waypoints.len() >= 2,
        scale_bar: scale_bar(bx1 - bx0, c.px_per_m),
        colour_bar: colour_bar(lo, hi),
    };
    let items = contents.items();
    let (at, _) = layout(&items, c.img.width(), m);
    for (item, (x, row)) in items.iter().zip(at) {
        let y = top + m.pad() + row * (m.row() + m.pad());
        item.draw(c, x as i64, y as i64, m);
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Frame, render};
    use super::*;
    use crate::world::pose::Pose;

    fn u8s(c: [f32; 3]) -> [u8; 3] {
        c.map(|v| v.round() as u8)
    }

    /// A map `cols` × `rows` cells of 1 cm rising 0.1 m a metre eastwards.
    fn slope(rows: usize, cols: usize) -> ElevationMap {
        let heights = (0..rows * cols).map(|i| (i % cols) as f32 * 1e-3).collect();
        ElevationMap::new(
            0.01,
            [0.0, 0.0],
            rows,
            cols,
            heights,
            crate::world::terrain::Fill::Min,
        )
        .unwrap()
    }

    fn bare(map: &ElevationMap) -> Scene<'_> {
        Scene {
            map,
            candidates: None,
            driven: &[],
            from: Pose::planar(0.5, 0.5, 0.0, 0.0),
            chosen: &[],
            waypoints: &[],
            start: Pose::planar(0.5, 0.5, 0.0, 0.0),
            goal: [1.5, 0.5],
            title: None,
        }
    }

    /// The panel's pixels: the rows under the map.
    fn panel_pixels(img: &image::RgbImage, map: &ElevationMap) -> Vec<[u8; 3]> {
        let top = Frame::new(map, img.width()).unwrap().map_height;
        img.enumerate_pixels()
            .filter(|p| p.1 >= top)
            .map(|p| p.2.0)
            .collect()
    }

    #[test]
    fn the_legend_lists_exactly_the_elements_present() {
        let map = slope(101, 201);
        let driven: Vec<Pose> = (0..5)
            .map(|i| Pose::planar(0.5 + 0.1 * i as f32, 0.5, 0.0, 0.0))
            .collect();
        let candidates: Vec<Pose> = (0..2 * 4)
            .map(|i| {
                Pose::planar(
                    1.0 + 0.05 * (i % 4) as f32,
                    0.4 + 0.2 * (i / 4) as f32,
                    0.0,
                    0.0,
                )
            })
            .collect();
        let costs = [1.0, 2.0];
        let full = Scene {
            candidates: Some((&candidates, 4, &costs)),
            driven: &driven,
            from: driven[4],
            chosen: &driven[1..],
            waypoints: &[[0.5, 0.5], [1.5, 0.5]],
            title: Some("goal"),
            ..bare(&map)
        };
        let swatches = [
            ("driven", u8s(DRIVEN)),
            ("predicted", u8s(PREDICTED)),
            ("best candidate", u8s(cost_colour(0.0))),
            ("worst candidate", u8s(cost_colour(1.0))),
            ("global path", u8s(GLOBAL)),
            ("title", u8s(TITLE)),
        ];
        let img = render(&full, 900).unwrap();
        let panel = panel_pixels(&img, &map);
        for (what, c) in swatches
            .into_iter()
            .chain([("start", u8s(START)), ("goal", u8s(GOAL))])
        {
            assert!(panel.contains(&c), "no {what} {c:?} in the legend");
        }
        let empty = render(&bare(&map), 900).unwrap();
        assert_eq!(
            empty.dimensions(),
            img.dimensions(),
            "the size follows the map alone"
        );
        let panel = panel_pixels(&empty, &map);
        for (what, c) in swatches {
            assert!(
                !panel.contains(&c),
                "{what} {c:?} in the legend of a scene without it"
            );
        }
        for c in [START, GOAL] {
            assert!(panel.contains(&u8s(c)));
        }
        // One pose is no path: the legend leaves the driven path out.
        let one = Scene {
            driven: &driven[..1],
            ..bare(&map)
        };
        let panel = panel_pixels(&render(&one, 900).unwrap(), &map);
        assert!(!panel.contains(&u8s(DRIVEN)));
    }

    #[test]
    fn the_scale_bar_is_as_long_as_its_label_says_and_about_a_fifth_of_the_map() {
        for (rows, cols, width) in [
            (101, 201, 900),
            (101, 201, 464),
            (301, 31, 300),
            (41, 1001, 1800),
        ] {
            let map = slope(rows, cols);
            let img = render(&bare(&map), width).unwrap();
            let f = Frame::new(&map, width).unwrap();
            // The longest run of label-coloured pixels in a row of the panel: the bar (text
            // strokes are at most five glyph pixels long).
            let text = u8s(TEXT);
            let mut longest = 0;
            for y in f.map_height..img.height() {
                let mut run = 0;
                for x in 0..img.width() {
                    run = if img.get_pixel(x, y).0 == text {
                        run + 1
                    } else {
                        0
                    };
                    longest = longest.max(run);
                }
            }
            let [bx0, _, bx1, _] = map.bounds();
            let (metres, label) = scale_length(bx1 - bx0);
            let said: f64 = label.strip_suffix(" m").unwrap().parse().unwrap();
            assert_eq!(said, metres, "{label}");
            let expected = said * f64::from(f.px_per_m);
            assert!(
                (f64::from(longest) - expected).abs() <= 1.0,
                "{longest} px for {label} at {} px/m",
                f.px_per_m
            );
            let fifth = f64::from(bx1 - bx0) / 5.0;
            assert!(
                (0.6..1.6).contains(&(metres / fifth)),
                "{label} for a {} m map",
                bx1 - bx0
            );
        }
    }

    #[test]
    fn scale_lengths_are_round_with_as_many_decimals_as_they_need() {
        let cases = [
            (5.0, 1.0, "1 m"),
            (4.0, 1.0, "1 m"),
            (2.4, 0.5, "0.5 m"),
            (0.12, 0.02, "0.02 m"),
            (60.0, 10.0, "10 m"),
            (9.0, 2.0, "2 m"),
            (300.0, 50.0, "50 m"),
        ];
        for (width, metres, label) in cases {
            assert_eq!(
                scale_length(width),
                (metres, label.to_string()),
                "{width} m"
            );
        }
        assert_eq!(scale_length(0.0), (1.0, "1 m".to_string()));
    }

    #[test]
    fn the_colour_bar_runs_from_the_lowest_to_the_highest_heights_colour() {
        let map = slope(101, 201);
        for width in [900, 300] {
            let img = render(&bare(&map), width).unwrap();
            let f = Frame::new(&map, width).unwrap();
            let (lo, hi) = (elevation_colour(0.0, 1.0), elevation_colour(1.0, 1.0));
            let (x0, y) = (f.map_height..img.height())
                .find_map(|y| {
                    (0..img.width())
                        .find(|&x| img.get_pixel(x, y).0 == lo)
                        .map(|x| (x, y))
                })
                .expect("no colour bar");
            // The bar ends where its frame is.
            let len = (x0..img.width())
                .take_while(|&x| img.get_pixel(x, y).0 != u8s(FRAME))
                .count() as u32;
            assert_eq!(len, Metrics::new(width).colour_bar(), "{width} px");
            assert_eq!(img.get_pixel(x0 + len - 1, y).0, hi, "{width} px");
        }
        assert_eq!(height_label(-0.001), "0.00 m");
        assert_eq!(height_label(0.214), "0.21 m");
        assert_eq!(height_label(-1.5), "-1.50 m");
    }

    #[test]
    fn every_label_character_has_a_glyph_and_others_draw_as_boxes() {
        let mut labels: Vec<String> = [
            Mark::Driven,
            Mark::Predicted,
            Mark::Global,
            Mark::Start,
            Mark::Goal,
        ]
        .map(|m| m.label().to_string())
        .into();
        labels.extend([CANDIDATES, WORST].map(String::from));
        labels.extend([-12.345, 0.0, 0.2, 1234.5].map(|h| match colour_bar(h, h) {
            Item::ColourBar { lo, hi } => lo + &hi,
            _ => unreachable!(),
        }));
        labels.extend([1e-3, 0.3, 4.0, 70.0, 2e4].map(|w| scale_length(w).1));
        for l in &labels {
            for ch in l.chars() {
                assert!(font::glyph(ch).is_some(), "no glyph for {ch:?} of {l:?}");
            }
        }
        // An unknown character is a box; a title of them is drawn without a panic.
        let map = slope(101, 201);
        let mut c = Canvas {
            img: image::RgbImage::new(40, 20),
            x0: 0.0,
            y1: 0.0,
            px_per_m: 1.0,
            bottom: 20,
        };
        let m = Metrics::new(40);
        text(&mut c, 0, 0, " €", TEXT, m);
        let top = (m.row() - font::HEIGHT) / 2;
        let lit = |x: u32, y: u32| c.img.get_pixel(x, top + y).0 == u8s(TEXT);
        assert!((0..font::WIDTH).all(|x| !lit(x, 0)), "a space");
        let left = font::ADVANCE;
        assert!(
            lit(left, 0) && lit(left + 4, 0) && lit(left, 6) && lit(left + 4, 6),
            "a box"
        );
        assert!(!lit(left + 2, 3), "a hollow box");
        for title in ["€ü\u{7f}\t☃", &"x".repeat(500), "", "  "] {
            let scene = Scene {
                title: Some(title),
                ..bare(&map)
            };
            for width in [16, 120, 900] {
                let img = render(&scene, width).unwrap();
                assert_eq!(
                    img.dimensions(),
                    Frame::new(&map, width)
                        .map(|f| (f.width, f.height))
                        .unwrap()
                );
            }
        }
    }

    #[test]
    fn the_panel_reserves_room_for_the_most_it_shows() {
        // At the default width: one row for the legend, one for the bars and the title.
        let map = slope(101, 201);
        let f = Frame::new(&map, 900).unwrap();
        let m = Metrics::new(900);
        assert_eq!(m.s, 2, "2× text at 900 px");
        assert_eq!(f.height - f.map_height, rows_height(2, m));
        // A real scene's panel never needs more rows than reserved, at any width.
        for width in [16, 64, 200, 464, 900, 1500, 4000] {
            let f = Frame::new(&map, width).unwrap();
            let m = Metrics::new(f.width);
            let most = Contents {
                title: Some(&"W".repeat(MAX_TITLE_CHARS + 5)),
                driven: true,
                predicted: true,
                candidates: true,
                global: true,
                scale_bar: scale_bar(2.0, f.px_per_m),
                colour_bar: colour_bar(-0.2, 0.2),
            };
            let rows = layout(&most.items(), f.width, m).1;
            assert!(
                rows_height(rows, m) <= f.height - f.map_height,
                "{width} px"
            );
        }
    }
}
