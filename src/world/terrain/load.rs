//! Elevation maps from files: NumPy `.npy` (a small parser of its own), safetensors (a `heights`
//! tensor with optional resolution and origin metadata; also written here) and 8- or 16-bit
//! grayscale PNG or BMP heightmaps, behind one dispatcher by extension, [`load_map`].
//!
//! Image rows: row 0 of an image is its top edge, which is the **+y** edge of the terrain (as in
//! Verti-Bench), while map row 0 is the lowest y. Images are therefore flipped on load: map row
//! `r` holds image row `rows − 1 − r`. Arrays (`.npy`, safetensors) are taken as they are: their
//! row 0 is map row 0.

use std::collections::HashMap;
use std::path::Path;

use image::{DynamicImage, ImageFormat, ImageReader, Limits};

use crate::budget;
use crate::error::{Error, Result};
use crate::model::tensors::{self, Tensor, TensorFile};
use crate::world::terrain::map::{ElevationMap, Fill};

/// Safetensors metadata key holding the resolution in metres per cell (a JSON number).
pub const RESOLUTION_KEY: &str = "vertiformer.map.resolution";
/// Safetensors metadata key holding the world `[x, y]` of cell `(0, 0)`'s centre (a JSON array).
pub const ORIGIN_KEY: &str = "vertiformer.map.origin";
/// Name of the safetensors tensor holding the `[rows, cols]` heights.
pub const HEIGHTS_TENSOR: &str = "heights";

/// The most cells a side of a map loaded from a file may have: 16384 (328 m at 2 cm a cell), far
/// beyond any robot's local map; a larger header is a corrupt or hostile file.
pub const MAX_MAP_SIDE: usize = 16384;

/// The most cells a map loaded from a file may have: 2²⁶ (8192 × 8192, 67 M cells, about
/// 1.5 GB while loading). Dimensions are checked from the file's header before any pixel is
/// decoded.
pub const MAX_MAP_CELLS: usize = 1 << 26;

/// The largest map file read: [`MAX_MAP_CELLS`] float64 values and 1 MiB of header. Files are
/// read only when they are regular files (not a FIFO or `/dev/zero`).
pub const MAX_MAP_FILE_BYTES: u64 = (MAX_MAP_CELLS as u64) * 8 + (1 << 20);

/// Errors naming the file `what` unless a `rows × cols` map fits [`MAX_MAP_SIDE`],
/// [`MAX_MAP_CELLS`] and the memory budget, `stored` being the bytes per cell of the decoded
/// file (its values are then widened to f64 and stored as f32).
pub(crate) fn check_map_size(what: &str, rows: usize, cols: usize, stored: usize) -> Result<()> {
    let cells = budget::product(&[rows, cols]);
    if rows > MAX_MAP_SIDE || cols > MAX_MAP_SIDE || cells > MAX_MAP_CELLS as u64 {
        return Err(Error::input(
            what,
            format!(
                "{cols}×{rows} cells (columns × rows): larger than a map may be \
                 ({MAX_MAP_SIDE} a side, {MAX_MAP_CELLS} in all)"
            ),
        ));
    }
    budget::check(
        what,
        &format!("loading a {cols}×{rows} map"),
        budget::product(&[rows, cols, stored + 8 + 4]),
    )
}

/// How a file's numbers become a map. Every format maps a stored number `v` to the height
/// `height_offset + height_scale · v` metres, where `v` is the array value for `.npy` and
/// safetensors and `value / max_value` (in `[0, 1]`: 255 for 8-bit, 65535 for 16-bit images) for
/// images. NaN in an array marks an unknown cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapOptions {
    /// Metres per cell (default 0.02). A safetensors file's [`RESOLUTION_KEY`] overrides it.
    pub resolution: f32,
    /// World `(x, y)` of the centre of map cell `(0, 0)`, the first column of the lowest-y row
    /// (default `[0, 0]`). A safetensors file's [`ORIGIN_KEY`] overrides it.
    pub origin: [f32; 2],
    /// Fill policy of the map (default [`Fill::RobotHeight`]).
    pub fill: Fill,
    /// Metres per stored unit (default 1: arrays in metres, images to `[0, 1]` m).
    pub height_scale: f32,
    /// Metres added to every height (default 0).
    pub height_offset: f32,
}

impl Default for MapOptions {
    fn default() -> Self {
        MapOptions {
            resolution: 0.02,
            origin: [0.0, 0.0],
            fill: Fill::default(),
            height_scale: 1.0,
            height_offset: 0.0,
        }
    }
}

/// Loads a map by the file's extension: `.npy`, `.safetensors`, `.png` or `.bmp`
/// (case-insensitive). Any other extension is an error naming the file.
pub fn load_map(path: &Path, opts: &MapOptions) -> Result<ElevationMap> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("npy") => load_npy(path, opts),
        Some("safetensors") => load_safetensors(path, opts),
        Some("png") | Some("bmp") => load_image(path, opts),
        _ => Err(Error::input(
            path.display().to_string(),
            "unknown map format: expected a .npy, .safetensors, .png or .bmp file \
             (Verti-Bench worlds load with World::load)",
        )),
    }
}

/// Loads a 2-D `[rows, cols]` little-endian float32 or float64 C-order `.npy` array (format
/// versions 1 to 3). Errors name the file and the header field at fault: bad magic, a truncated
/// header or data, a dtype other than `<f4`/`<f8`, other than 2 dimensions, Fortran order.
pub fn load_npy(path: &Path, opts: &MapOptions) -> Result<ElevationMap> {
    let what = path.display().to_string();
    let bytes = read(path)?;
    let (shape, values) = parse_npy(&bytes, &what)?;
    build_map(&what, shape, values, opts)
}

/// Loads the `heights` tensor (`[rows, cols]`, f32, f64, f16 or bf16) of a safetensors file;
/// [`RESOLUTION_KEY`] and [`ORIGIN_KEY`] in its metadata override `opts`.
pub fn load_safetensors(path: &Path, opts: &MapOptions) -> Result<ElevationMap> {
    let what = path.display().to_string();
    let file = TensorFile::read(path)?;
    if let Some(&[rows, cols]) = file.shape(HEIGHTS_TENSOR) {
        check_map_size(&what, rows, cols, 4)?;
    }
    let tensor = file
        .f32(HEIGHTS_TENSOR)
        .map_err(|e| Error::input(&what, e.to_string()))?;
    let &[rows, cols] = tensor.shape.as_slice() else {
        return Err(Error::input(
            &what,
            format!(
                "tensor `{HEIGHTS_TENSOR}` has shape {:?}: expected 2 dimensions [rows, cols]",
                tensor.shape
            ),
        ));
    };
    let mut opts = *opts;
    if let Some(s) = file.metadata().get(RESOLUTION_KEY) {
        opts.resolution = serde_json::from_str(s).map_err(|_| {
            Error::input(
                &what,
                format!("metadata `{RESOLUTION_KEY}` = `{s}` is not a number"),
            )
        })?;
    }
    if let Some(s) = file.metadata().get(ORIGIN_KEY) {
        opts.origin = serde_json::from_str(s).map_err(|_| {
            Error::input(
                &what,
                format!("metadata `{ORIGIN_KEY}` = `{s}` is not a JSON array [x, y]"),
            )
        })?;
    }
    let values = tensor.data.into_iter().map(f64::from).collect();
    build_map(&what, [rows, cols], values, &opts)
}

/// Writes a map as safetensors: its heights (NaN kept) as the f32 tensor `heights`
/// `[rows, cols]`, and its resolution and origin under [`RESOLUTION_KEY`] and [`ORIGIN_KEY`], so
/// that [`load_safetensors`] gives the same map back (with the fill policy of its options).
pub fn save_safetensors(map: &ElevationMap, path: &Path) -> Result<()> {
    let tensor = Tensor::new(vec![map.rows(), map.cols()], map.heights().to_vec());
    let what = path.display().to_string();
    let json_err = |e: serde_json::Error| Error::input(&what, e.to_string());
    let metadata = HashMap::from([
        (
            RESOLUTION_KEY.to_string(),
            serde_json::to_string(&map.resolution()).map_err(json_err)?,
        ),
        (
            ORIGIN_KEY.to_string(),
            serde_json::to_string(&map.origin()).map_err(json_err)?,
        ),
    ]);
    tensors::write(
        path,
        &[(HEIGHTS_TENSOR.to_string(), tensor)],
        Some(metadata),
    )
}

/// Loads an 8- or 16-bit grayscale PNG or BMP heightmap (RGB images are accepted when every
/// pixel is gray, as palette BMPs decode; alpha is ignored), flipped so that the image's top row
/// is the map's highest-y row.
pub fn load_image(path: &Path, opts: &MapOptions) -> Result<ElevationMap> {
    let what = path.display().to_string();
    let format =
        ImageFormat::from_path(path).map_err(|e| Error::format(IMAGE, &what, e.to_string()))?;
    let bytes = read(path)?;
    let (shape, values) = decode_gray(&bytes, format, &what)?;
    build_map(&what, shape, values, opts)
}

/// What the BMP decoder does not check itself: the pixel data must start after the headers
/// and inside the file, and the bitmap must be uncompressed (BI_RGB or BI_BITFIELDS), as
/// Verti-Bench's are; an RLE flag on raw data decoded into a plausible-looking map.
fn check_bmp_header(bytes: &[u8]) -> std::result::Result<(), String> {
    let u32_at = |i: usize| {
        bytes
            .get(i..i + 4)
            .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")))
    };
    let (Some(offset), Some(dib)) = (u32_at(10), u32_at(14)) else {
        return Err("truncated BMP header".into());
    };
    let headers = 14u64 + u64::from(dib);
    if u64::from(offset) < headers || u64::from(offset) > bytes.len() as u64 {
        return Err(format!(
            "BMP pixel data offset {offset} is not between the end of the headers ({headers}) \
             and the end of the {}-byte file",
            bytes.len()
        ));
    }
    if dib >= 40 {
        let compression = u32_at(30).ok_or("truncated BMP header")?;
        if !matches!(compression, 0 | 3) {
            return Err(format!(
                "BMP compression {compression} (RLE or embedded JPEG/PNG): only uncompressed \
                 bitmaps are read; save it uncompressed"
            ));
        }
    }
    Ok(())
}

/// Decodes a grayscale image into `[rows, cols]` and row-major values in `[0, 1]`, map row 0
/// being the image's bottom row. `what` names the image in errors.
pub(crate) fn decode_gray(
    bytes: &[u8],
    format: ImageFormat,
    what: &str,
) -> Result<([usize; 2], Vec<f64>)> {
    let bad = |e: image::ImageError| {
        Error::format(IMAGE, what, format!("cannot decode it as {format:?}: {e}"))
    };
    if format == ImageFormat::Bmp {
        check_bmp_header(bytes).map_err(|why| Error::format(IMAGE, what, why))?;
    }
    let reader = || ImageReader::with_format(std::io::Cursor::new(bytes), format);
    // The header's dimensions first: a small file can claim billions of pixels.
    let (w, h) = reader().into_dimensions().map_err(bad)?;
    check_map_size(what, h as usize, w as usize, 8)?;
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_MAP_SIDE as u32);
    limits.max_image_height = Some(MAX_MAP_SIDE as u32);
    limits.max_alloc = Some(budget::memory_budget()?);
    let mut decoder = reader();
    decoder.limits(limits);
    let img = decoder.decode().map_err(bad)?;
    let (cols, rows) = (img.width() as usize, img.height() as usize);
    let top_down = match &img {
        DynamicImage::ImageLuma8(b) => gray(what, b.as_raw(), 1, false)?,
        DynamicImage::ImageLumaA8(b) => gray(what, b.as_raw(), 2, false)?,
        DynamicImage::ImageRgb8(b) => gray(what, b.as_raw(), 3, true)?,
        DynamicImage::ImageRgba8(b) => gray(what, b.as_raw(), 4, true)?,
        DynamicImage::ImageLuma16(b) => gray(what, b.as_raw(), 1, false)?,
        DynamicImage::ImageLumaA16(b) => gray(what, b.as_raw(), 2, false)?,
        DynamicImage::ImageRgb16(b) => gray(what, b.as_raw(), 3, true)?,
        DynamicImage::ImageRgba16(b) => gray(what, b.as_raw(), 4, true)?,
        other => {
            return Err(Error::input(
                what,
                format!(
                    "{:?} pixels: a heightmap must be 8- or 16-bit grayscale",
                    other.color()
                ),
            ));
        }
    };
    let flipped = top_down.chunks_exact(cols.max(1)).rev().flatten().copied();
    Ok(([rows, cols], flipped.collect()))
}

/// One sample type of a grayscale image: its value and the largest value it can hold.
trait Sample: Copy + PartialEq {
    const MAX: f64;
    fn value(self) -> f64;
}

impl Sample for u8 {
    const MAX: f64 = u8::MAX as f64;
    fn value(self) -> f64 {
        f64::from(self)
    }
}

impl Sample for u16 {
    const MAX: f64 = u16::MAX as f64;
    fn value(self) -> f64 {
        f64::from(self)
    }
}

/// The first channel of each pixel divided by the sample's maximum; with `colour`, an error
/// naming the first pixel whose red, green and blue differ.
fn gray<T: Sample>(what: &str, raw: &[T], channels: usize, colour: bool) -> Result<Vec<f64>> {
    raw.chunks_exact(channels)
        .enumerate()
        .map(|(i, px)| {
            if colour && !(px[0] == px[1] && px[1] == px[2]) {
                return Err(Error::input(
                    what,
                    format!(
                        "pixel {i} is not gray (R, G, B differ): a heightmap must be grayscale"
                    ),
                ));
            }
            Ok(px[0].value() / T::MAX)
        })
        .collect()
}

/// The map from `[rows, cols]` stored values with `opts`' scale, offset, placement and fill;
/// errors (including the map's own) name the file.
pub(crate) fn build_map(
    what: &str,
    [rows, cols]: [usize; 2],
    values: Vec<f64>,
    opts: &MapOptions,
) -> Result<ElevationMap> {
    for (name, v) in [
        ("height_scale", opts.height_scale),
        ("height_offset", opts.height_offset),
    ] {
        if !v.is_finite() {
            return Err(Error::input(name, format!("{v} is not finite")));
        }
    }
    let (scale, offset) = (f64::from(opts.height_scale), f64::from(opts.height_offset));
    let heights = values
        .into_iter()
        .map(|v| (offset + scale * v) as f32)
        .collect();
    ElevationMap::new(opts.resolution, opts.origin, rows, cols, heights, opts.fill)
        .map_err(|e| Error::input(what, e.to_string()))
}

fn read(path: &Path) -> Result<Vec<u8>> {
    crate::files::read_regular(path, MAX_MAP_FILE_BYTES)
}

/// The names [`Error::Format`] gives the map formats read here (beside safetensors).
const NPY: &str = "NumPy .npy";
const IMAGE: &str = "PNG or BMP image";

/// The magic string that opens every `.npy` file.
const NPY_MAGIC: &[u8] = b"\x93NUMPY";

/// Parses a `.npy` file into its 2-D shape and values (widened to f64).
fn parse_npy(bytes: &[u8], what: &str) -> Result<([usize; 2], Vec<f64>)> {
    let bad = |reason: String| Error::format(NPY, what, reason);
    if bytes.len() < NPY_MAGIC.len() + 2 || &bytes[..NPY_MAGIC.len()] != NPY_MAGIC {
        return Err(bad("not a NumPy .npy file (bad magic)".into()));
    }
    let major = bytes[6];
    let (len_bytes, header_start) = match major {
        1 => (2, 10),
        2 | 3 => (4, 12),
        v => return Err(bad(format!(".npy format version {v} is not 1, 2 or 3"))),
    };
    if bytes.len() < header_start {
        return Err(bad(
            "truncated: the file ends inside the header length".into()
        ));
    }
    let header_len = bytes[8..8 + len_bytes]
        .iter()
        .rev()
        .fold(0usize, |acc, &b| (acc << 8) | usize::from(b));
    let data_start = header_start + header_len;
    let header = bytes.get(header_start..data_start).ok_or_else(|| {
        bad(format!(
            "truncated: the file ends inside the {header_len}-byte header"
        ))
    })?;
    let header = std::str::from_utf8(header).map_err(|_| bad("the header is not text".into()))?;
    let header = NpyHeader::parse(header).map_err(|reason| bad(format!("header: {reason}")))?;

    let size = match header.descr.as_str() {
        "<f4" => 4,
        "<f8" => 8,
        d => {
            return Err(bad(format!(
                "header field `descr` is '{d}': expected '<f4' or '<f8' \
                 (little-endian float32 or float64)"
            )));
        }
    };
    if header.fortran_order {
        return Err(bad(
            "header field `fortran_order` is True: only C-order (row-major) arrays are read".into(),
        ));
    }
    let &[rows, cols] = header.shape.as_slice() else {
        return Err(bad(format!(
            "header field `shape` is {:?}: expected 2 dimensions [rows, cols]",
            header.shape
        )));
    };
    check_map_size(what, rows, cols, size)?;
    let need = rows
        .checked_mul(cols)
        .and_then(|n| n.checked_mul(size))
        .ok_or_else(|| {
            bad(format!(
                "header field `shape` ({rows}, {cols}) is too large"
            ))
        })?;
    let data = &bytes[data_start..];
    if data.len() != need {
        let how = if data.len() < need {
            "truncated"
        } else {
            "trailing bytes"
        };
        return Err(bad(format!(
            "{how}: the data holds {} bytes, shape ({rows}, {cols}) of {} needs {need}",
            data.len(),
            header.descr
        )));
    }
    let values = match size {
        4 => data
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
            .collect(),
        _ => data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("chunk of 8")))
            .collect(),
    };
    Ok(([rows, cols], values))
}

/// The three fields of a `.npy` header (a Python dict literal).
#[derive(Debug, PartialEq)]
struct NpyHeader {
    descr: String,
    fortran_order: bool,
    shape: Vec<usize>,
}

/// A value in a `.npy` header dict.
enum Value {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
}

impl NpyHeader {
    /// Parses `{'descr': '<f4', 'fortran_order': False, 'shape': (3, 4), }` (keys in any order,
    /// either quote style, unknown keys skipped); the error says what is wrong or missing.
    fn parse(text: &str) -> std::result::Result<NpyHeader, String> {
        let mut p = Cursor {
            s: text.trim_end(),
            i: 0,
        };
        p.expect('{')?;
        let (mut descr, mut fortran_order, mut shape) = (None, None, None);
        while !p.eat('}') {
            let key = p.string()?;
            p.expect(':')?;
            match (key.as_str(), p.value()?) {
                ("descr", Value::Str(s)) => descr = Some(s),
                ("fortran_order", Value::Bool(b)) => fortran_order = Some(b),
                ("shape", Value::Tuple(t)) => shape = Some(t),
                ("descr" | "fortran_order" | "shape", _) => {
                    return Err(format!("field `{key}` has the wrong type"));
                }
                _ => {}
            }
            if !p.eat(',') {
                p.expect('}')?;
                break;
            }
        }
        if !p.rest().is_empty() {
            return Err(format!("unexpected `{}` after the dict", p.rest()));
        }
        let missing = |k: &str| format!("field `{k}` is missing");
        Ok(NpyHeader {
            descr: descr.ok_or_else(|| missing("descr"))?,
            fortran_order: fortran_order.ok_or_else(|| missing("fortran_order"))?,
            shape: shape.ok_or_else(|| missing("shape"))?,
        })
    }
}

/// A position in header text.
struct Cursor<'a> {
    s: &'a str,
    i: usize,
}

impl Cursor<'_> {
    fn rest(&self) -> &str {
        &self.s[self.i..]
    }

    fn skip_ws(&mut self) {
        let rest = self.rest();
        self.i += rest.len() - rest.trim_start().len();
    }

    /// Skips whitespace, then consumes `c` if it is next.
    fn eat(&mut self, c: char) -> bool {
        self.skip_ws();
        let hit = self.rest().starts_with(c);
        if hit {
            self.i += c.len_utf8();
        }
        hit
    }

    fn expect(&mut self, c: char) -> std::result::Result<(), String> {
        if self.eat(c) {
            Ok(())
        } else {
            Err(format!("expected `{c}` at `{}`", self.rest()))
        }
    }

    fn string(&mut self) -> std::result::Result<String, String> {
        self.skip_ws();
        let quote = self
            .rest()
            .chars()
            .next()
            .filter(|&q| q == '\'' || q == '"')
            .ok_or_else(|| format!("expected a quoted string at `{}`", self.rest()))?;
        let body = &self.rest()[1..];
        let end = body
            .find(quote)
            .ok_or_else(|| "unterminated string".to_string())?;
        let s = body[..end].to_string();
        self.i += end + 2;
        Ok(s)
    }

    fn value(&mut self) -> std::result::Result<Value, String> {
        self.skip_ws();
        let rest = self.rest();
        if rest.starts_with(['\'', '"']) {
            return self.string().map(Value::Str);
        }
        for (word, b) in [("True", true), ("False", false)] {
            if rest.starts_with(word) {
                self.i += word.len();
                return Ok(Value::Bool(b));
            }
        }
        self.expect('(')?;
        let mut dims = Vec::new();
        while !self.eat(')') {
            self.skip_ws();
            let digits = self.rest().len()
                - self
                    .rest()
                    .trim_start_matches(|c: char| c.is_ascii_digit())
                    .len();
            let n = self.rest()[..digits]
                .parse()
                .map_err(|_| format!("expected a dimension at `{}`", self.rest()))?;
            self.i += digits;
            dims.push(n);
            if !self.eat(',') {
                self.expect(')')?;
                break;
            }
        }
        Ok(Value::Tuple(dims))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_parses_as_numpy_writes_it() {
        let h =
            NpyHeader::parse("{'descr': '<f8', 'fortran_order': False, 'shape': (3, 4), }   \n")
                .unwrap();
        assert_eq!(
            h,
            NpyHeader {
                descr: "<f8".into(),
                fortran_order: false,
                shape: vec![3, 4]
            }
        );
        let h =
            NpyHeader::parse(r#"{"shape": (7,), "fortran_order": True, "descr": "<f4"}"#).unwrap();
        assert_eq!((h.shape, h.fortran_order), (vec![7], true));
        assert_eq!(
            NpyHeader::parse("{'shape': ()}").unwrap_err(),
            "field `descr` is missing"
        );
    }

    #[test]
    fn header_errors_say_where() {
        for (text, want) in [
            ("'descr': '<f4'}", "expected `{`"),
            ("{'descr': <f4}", "expected `(`"),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (3, x)}",
                "dimension",
            ),
            (
                "{'descr': True, 'fortran_order': False, 'shape': (3,)}",
                "`descr`",
            ),
            ("{'descr': '<f4}", "unterminated"),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2)} x",
                "after the dict",
            ),
        ] {
            let e = NpyHeader::parse(text).unwrap_err();
            assert!(e.contains(want), "{text}: {e}");
        }
    }

    #[test]
    fn gray_rejects_colour_and_flips_rows() {
        let e = gray::<u8>("x.bmp", &[1, 1, 1, 2, 3, 2], 3, true).unwrap_err();
        assert!(e.to_string().contains("pixel 1"), "{e}");
        // A 2×3 gray image: top row 0, 51, 102; bottom row 153, 204, 255.
        let img = image::GrayImage::from_raw(3, 2, vec![0, 51, 102, 153, 204, 255]).unwrap();
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), ImageFormat::Png)
            .unwrap();
        let (shape, v) = decode_gray(&png, ImageFormat::Png, "x.png").unwrap();
        assert_eq!(shape, [2, 3]);
        assert_eq!(v, [0.6, 0.8, 1.0, 0.0, 0.2, 0.4]);
    }
}
