//! The elevation map on the device ([`GpuMap`]): row-major heights with unknown cells as a
//! sentinel (WGSL may assume there is no NaN), uploaded once per planner.

use crate::error::{Error, Result};
use crate::gpu::context::{Gpu, backend_error};
use crate::world::terrain::MAX_HEIGHT;
use crate::world::{ElevationMap, Fill};

/// What an unknown (NaN) cell is uploaded as: WGSL may assume there is no NaN, so the shader
/// tests for values below [`UNKNOWN_BELOW`] instead.
const UNKNOWN_SENTINEL: f32 = -3.0e38;

/// Known heights must lie above this (`UNKNOWN_BELOW` in the shader).
const UNKNOWN_BELOW: f32 = -1.0e30;

/// An elevation map on the device: row-major heights with unknown cells as a sentinel, and
/// the grid and fill parameters, taken from the map at upload (a later change of the host map
/// needs a new upload).
#[derive(Debug)]
pub struct GpuMap {
    pub(super) heights: wgpu::Buffer,
    pub(super) rows: u32,
    pub(super) cols: u32,
    pub(super) origin: [f32; 2],
    pub(super) resolution: f32,
    /// `None`: the robot's height; else the fill height.
    pub(super) fill: Option<f32>,
}

// Every height a map holds reads as known on the device.
const _: () = assert!(-MAX_HEIGHT > UNKNOWN_BELOW);

impl GpuMap {
    /// Uploads `map` after checking that its heights fit one storage binding of the device
    /// (every known height lies above the unknown sentinel: a map holds at most
    /// ±[`MAX_HEIGHT`] m).
    pub fn new(gpu: &Gpu, map: &ElevationMap) -> Result<GpuMap> {
        let bytes = 4 * map.heights().len() as u64;
        let limit = max_binding(gpu);
        if bytes > limit {
            return Err(backend_error(format!(
                "the {}×{} elevation map needs {bytes} bytes, adapter `{}` binds at most \
                 {limit} per storage buffer",
                map.rows(),
                map.cols(),
                gpu.info().name
            )));
        }
        let (rows, cols) = (u32::try_from(map.rows()), u32::try_from(map.cols()));
        let (Ok(rows), Ok(cols)) = (rows, cols) else {
            return Err(Error::input(
                "heights",
                "too many rows or columns for the GPU",
            ));
        };
        let data: Vec<f32> = map
            .heights()
            .iter()
            .map(|&h| if h.is_nan() { UNKNOWN_SENTINEL } else { h })
            .collect();
        Ok(GpuMap {
            heights: gpu.upload("elevation map", &data)?,
            rows,
            cols,
            origin: map.origin(),
            resolution: map.resolution(),
            fill: match map.fill() {
                Fill::RobotHeight => None,
                _ => Some(map.fill_value(0.0)),
            },
        })
    }
}

/// Largest storage binding of the device, in bytes.
pub(super) fn max_binding(gpu: &Gpu) -> u64 {
    let l = gpu.limits();
    l.max_storage_buffer_binding_size.min(l.max_buffer_size)
}
