//! The 64 Verti-Bench *training* maps of `terrain/verti_bench_maps/`, compiled in (1.1 MB) so
//! that `vertiformer collect`'s default terrain (`maps`) needs no file beside the binary and
//! no path of the machine that built it. They are the files of that folder, byte for byte, in
//! the order `maps:DIR` reads a folder (file names sorted), so `maps` and
//! `maps:terrain/verti_bench_maps` collect the same data. Their MIT licence travels with them
//! ([`TRAINING_MAPS_LICENSE`]).

use image::ImageFormat;

use crate::error::Result;
use crate::world::terrain::load::{MapOptions, build_map, decode_gray};
use crate::world::terrain::map::ElevationMap;

/// One compiled-in training map: its file name (`17.bmp`) and its 8-bit grayscale BMP.
#[derive(Debug, Clone, Copy)]
pub struct TrainingMap {
    /// The file name in `terrain/verti_bench_maps/`.
    pub name: &'static str,
    /// The file's bytes.
    pub bmp: &'static [u8],
}

impl TrainingMap {
    /// The map as [`load_map`](crate::world::terrain::load_map) reads its file with `opts`.
    pub fn load(&self, opts: &MapOptions) -> Result<ElevationMap> {
        let what = format!("built-in training map {}", self.name);
        let (shape, values) = decode_gray(self.bmp, ImageFormat::Bmp, &what)?;
        build_map(&what, shape, values, opts)
    }
}

macro_rules! training_maps {
    ($($n:literal),* $(,)?) => {
        [$(TrainingMap {
            name: concat!($n, ".bmp"),
            bmp: include_bytes!(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/terrain/verti_bench_maps/",
                $n,
                ".bmp"
            )),
        }),*]
    };
}

/// The compiled-in training maps, sorted by file name (`1.bmp`, `10.bmp`, …, `9.bmp`).
pub const TRAINING_MAPS: [TrainingMap; 64] = training_maps![
    "1", "10", "11", "12", "13", "14", "15", "16", "17", "18", "19", "2", "20", "21", "22", "23",
    "24", "25", "26", "27", "28", "29", "3", "30", "31", "32", "33", "34", "35", "36", "37", "38",
    "39", "4", "40", "41", "42", "43", "44", "45", "46", "47", "48", "49", "5", "50", "51", "52",
    "53", "54", "55", "56", "57", "58", "59", "6", "60", "61", "62", "63", "64", "7", "8", "9"
];

/// The MIT licence of Verti-Bench, under which the training maps are shipped.
pub const TRAINING_MAPS_LICENSE: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/terrain/verti_bench_maps/LICENSE"
));
