//! Safetensors files as named f32 tensors: reading (with dtype conversion and clear errors for
//! truncated or corrupt files) and writing (with `__metadata__`).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::error::{Error, Result, SAFETENSORS};
use crate::model::header;

/// Largest safetensors file [`TensorFile::read`] accepts: 8 GiB, about 100 times a paper-size
/// checkpoint in f32 (85 MB) and far beyond any input batch a planner makes.
pub const MAX_FILE_BYTES: u64 = 8 << 30;

/// One tensor converted to f32, with its shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Shape, outermost dimension first.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

impl Tensor {
    /// A tensor from a shape and row-major data (lengths must agree).
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        Tensor { shape, data }
    }
}

/// Where a tensor lies in a parsed file.
#[derive(Debug, Clone)]
struct Entry {
    dtype: Dtype,
    shape: Vec<usize>,
    range: std::ops::Range<usize>,
}

/// A whole safetensors file read once into memory and validated.
#[derive(Debug)]
pub struct TensorFile {
    what: String,
    bytes: Vec<u8>,
    entries: BTreeMap<String, Entry>,
    metadata: HashMap<String, String>,
}

impl TensorFile {
    /// Reads and validates a file. Only a regular file of at most [`MAX_FILE_BYTES`] is read:
    /// a device (`/dev/zero`), a pipe or a directory is refused before anything is allocated.
    pub fn read(path: &Path) -> Result<Self> {
        let what = path.display().to_string();
        // The header first: a file whose header is bad is refused before its body is read.
        let (head, len) = crate::files::read_head(path, header::HEAD_BYTES)?;
        if len <= MAX_FILE_BYTES {
            header::check_head(&head, len, &what)?;
        }
        let bytes = crate::files::read_regular(path, MAX_FILE_BYTES)?;
        Self::from_bytes(bytes, what)
    }

    /// Validates an in-memory file; `what` names it in errors.
    pub fn from_bytes(bytes: Vec<u8>, what: impl Into<String>) -> Result<Self> {
        let what = what.into();
        header::check(&bytes, &what)?;
        let (entries, metadata) = {
            let st = SafeTensors::deserialize(&bytes)
                .map_err(|e| Error::format(SAFETENSORS, what.clone(), describe(&e, bytes.len())))?;
            let mut entries = BTreeMap::new();
            for (name, view) in st.iter() {
                let start = view.data().as_ptr() as usize - bytes.as_ptr() as usize;
                entries.insert(
                    name.to_string(),
                    Entry {
                        dtype: view.dtype(),
                        shape: view.shape().to_vec(),
                        range: start..start + view.data().len(),
                    },
                );
            }
            let (_, meta) = SafeTensors::read_metadata(&bytes)
                .map_err(|e| Error::format(SAFETENSORS, what.clone(), describe(&e, bytes.len())))?;
            (entries, meta.metadata().clone().unwrap_or_default())
        };
        Ok(TensorFile {
            what,
            bytes,
            entries,
            metadata,
        })
    }

    /// The file's name as used in errors.
    pub fn what(&self) -> &str {
        &self.what
    }

    /// Tensor names in sorted order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.entries.keys().map(String::as_str)
    }

    /// Whether a tensor of this name exists.
    pub fn contains(&self, name: &str) -> bool {
        self.entries.contains_key(name)
    }

    /// The `__metadata__` entries (empty when the file has none).
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// Shape of a tensor, if present.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.entries.get(name).map(|e| e.shape.as_slice())
    }

    /// Dtype name of a tensor, if present.
    pub fn dtype(&self, name: &str) -> Option<String> {
        self.entries.get(name).map(|e| format!("{:?}", e.dtype))
    }

    /// A float tensor (f32, f16, bf16 or f64) converted to f32.
    pub fn f32(&self, name: &str) -> Result<Tensor> {
        let e = self.entry(name)?;
        let raw = &self.bytes[e.range.clone()];
        let data: Vec<f32> = match e.dtype {
            Dtype::F32 => raw
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            Dtype::F16 => raw
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            Dtype::BF16 => raw
                .chunks_exact(2)
                .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            Dtype::F64 => self.f64_values(raw).into_iter().map(|v| v as f32).collect(),
            other => {
                return Err(Error::Dtype {
                    name: name.to_string(),
                    dtype: format!("{other:?}"),
                    allowed: "F32, F16, BF16 or F64",
                });
            }
        };
        Ok(Tensor::new(e.shape.clone(), data))
    }

    /// A float tensor at full precision (f64 kept as is; f32, f16, bf16 widened). Used to
    /// compare against the reference's float64 goldens.
    pub fn f64(&self, name: &str) -> Result<(Vec<usize>, Vec<f64>)> {
        let e = self.entry(name)?;
        if e.dtype == Dtype::F64 {
            let raw = &self.bytes[e.range.clone()];
            return Ok((e.shape.clone(), self.f64_values(raw)));
        }
        let t = self.f32(name)?;
        Ok((t.shape, t.data.into_iter().map(f64::from).collect()))
    }

    fn f64_values(&self, raw: &[u8]) -> Vec<f64> {
        raw.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("chunk of 8")))
            .collect()
    }

    fn entry(&self, name: &str) -> Result<&Entry> {
        self.entries.get(name).ok_or_else(|| Error::MissingTensor {
            name: name.to_string(),
        })
    }
}

/// A readable reason for a safetensors parse error.
fn describe(e: &safetensors::SafeTensorError, len: usize) -> String {
    use safetensors::SafeTensorError as E;
    match e {
        E::HeaderTooSmall => format!("file is {len} bytes, too short for the 8-byte header length"),
        E::HeaderTooLarge => {
            "header length field is larger than the 100 MB safetensors allows".into()
        }
        E::InvalidHeaderLength => {
            format!("header length field points past the end of the {len}-byte file (truncated?)")
        }
        E::MetadataIncompleteBuffer => {
            format!("tensor data offsets do not match the {len}-byte file (truncated or padded)")
        }
        other => other.to_string(),
    }
}

/// Serialises f32 tensors with optional `__metadata__` into safetensors bytes. Equal inputs give
/// equal bytes: the header's keys are sorted (`canonical_header`).
pub fn to_bytes(
    tensors: &[(String, Tensor)],
    metadata: Option<HashMap<String, String>>,
) -> Result<Vec<u8>> {
    let views: Vec<TensorRef<'_>> = tensors
        .iter()
        .map(|(n, t)| TensorRef {
            name: n,
            shape: &t.shape,
            data: &t.data,
        })
        .collect();
    refs_to_bytes(&views, metadata)
}

/// A tensor to serialise, borrowed: its name, shape and f32 values.
#[derive(Debug, Clone, Copy)]
pub struct TensorRef<'a> {
    /// The tensor's name in the file.
    pub name: &'a str,
    /// Its shape.
    pub shape: &'a [usize],
    /// Its values, row-major.
    pub data: &'a [f32],
}

/// [`to_bytes`] of borrowed tensors: the file's bytes are the only copy of the values made
/// (a dataset shard is written without cloning its patches).
pub fn refs_to_bytes(
    tensors: &[TensorRef<'_>],
    metadata: Option<HashMap<String, String>>,
) -> Result<Vec<u8>> {
    let views = tensors
        .iter()
        .map(|t| {
            safetensors::tensor::TensorView::new(Dtype::F32, t.shape.to_vec(), le_bytes(t.data))
                .map(|v| (t.name.to_string(), v))
                .map_err(|e| Error::format(SAFETENSORS, t.name, e.to_string()))
        })
        .collect::<Result<Vec<_>>>()?;
    let bytes = safetensors::serialize(views, metadata)
        .map_err(|e| Error::format(SAFETENSORS, "output", e.to_string()))?;
    canonical_header(bytes)
}

/// The same file with its JSON header's object keys sorted. safetensors writes `__metadata__`
/// from a `HashMap`, whose order changes from one map to the next, so two runs with one seed
/// wrote different bytes. Sorting keeps every key and value, so the compact JSON has the same
/// length and the padding (spaces, up to the 8-byte-aligned length the header had) and every
/// data offset stay as they were.
fn canonical_header(mut bytes: Vec<u8>) -> Result<Vec<u8>> {
    let (n, value) = header::parse(&bytes, "output")?;
    // serde_json's map is ordered by key (no `preserve_order` feature in this build).
    let mut sorted = serde_json::to_vec(&value)
        .map_err(|e| Error::format(SAFETENSORS, "output", e.to_string()))?;
    if sorted.len() > n {
        return Err(Error::format(
            SAFETENSORS,
            "output",
            "safetensors header: sorting its keys changed its length",
        ));
    }
    sorted.resize(n, b' ');
    bytes[8..8 + n].copy_from_slice(&sorted);
    Ok(bytes)
}

/// Writes f32 tensors with optional metadata to a file, atomically ([`crate::files::write_atomic`]:
/// a temporary beside it, renamed into place), so a failure never leaves a half-written file.
pub fn write(
    path: &Path,
    tensors: &[(String, Tensor)],
    metadata: Option<HashMap<String, String>>,
) -> Result<()> {
    let bytes = to_bytes(tensors, metadata)?;
    crate::files::write_atomic(path, &bytes)
}

/// The little-endian bytes of `v` (safetensors' byte order), borrowed: f32 in memory is
/// little-endian on every target this crate builds for.
fn le_bytes(v: &[f32]) -> &[u8] {
    const _: () = assert!(
        cfg!(target_endian = "little"),
        "safetensors stores little-endian"
    );
    bytemuck::cast_slice(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metadata() -> HashMap<String, String> {
        (0..24)
            .map(|i| (format!("key{i}"), format!("value \"{i}\"")))
            .collect()
    }

    /// Two maps with the same entries iterate in different orders (each has its own random
    /// hasher state); the bytes must not depend on that.
    #[test]
    fn equal_tensors_and_metadata_give_equal_bytes() {
        let tensors = [
            ("b".to_string(), Tensor::new(vec![2], vec![1.0, 2.0])),
            (
                "a".to_string(),
                Tensor::new(vec![1, 3], vec![3.0, 4.0, 5.0]),
            ),
        ];
        let first = to_bytes(&tensors, Some(metadata())).unwrap();
        for _ in 0..8 {
            assert_eq!(to_bytes(&tensors, Some(metadata())).unwrap(), first);
        }
        let back = TensorFile::from_bytes(first, "memory").unwrap();
        assert_eq!(back.metadata(), &metadata());
        assert_eq!(back.f32("a").unwrap(), tensors[1].1);
    }
}
