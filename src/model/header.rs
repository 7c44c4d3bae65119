//! Validation of a safetensors header before the `safetensors` crate sees it, so that every
//! fault names its tensor: an unknown dtype, a shape whose size disagrees with its byte range,
//! a hole or an overlap between two tensors (naming both), and a data section that is truncated
//! or padded.

use crate::error::{Error, Result, SAFETENSORS};

/// Largest header the safetensors format allows (100 MB).
const MAX_HEADER: usize = 100_000_000;

/// One tensor's entry as the header declares it.
struct Declared {
    name: String,
    start: usize,
    end: usize,
}

/// Bits per element of a dtype name, `None` for a name the format does not define.
fn dtype_bits(dtype: &str) -> Option<usize> {
    Some(match dtype {
        "BOOL" | "U8" | "I8" | "F8_E5M2" | "F8_E4M3" | "F8_E8M0" => 8,
        "F4" => 4,
        "F6_E2M3" | "F6_E3M2" => 6,
        "I16" | "U16" | "F16" | "BF16" => 16,
        "I32" | "U32" | "F32" => 32,
        "I64" | "U64" | "F64" | "C64" => 64,
        _ => return None,
    })
}

/// The header of a whole safetensors file held in `bytes`: its length `n` (the data starts at
/// `8 + n`) and its JSON; `what` names the file in errors.
pub fn parse(bytes: &[u8], what: &str) -> Result<(usize, serde_json::Value)> {
    parse_head(bytes, bytes.len() as u64, what)
}

/// [`parse`] from the file's first bytes `head` alone (at least its `8 + n` header bytes, or
/// the whole file when shorter) and its length `len`.
fn parse_head(head: &[u8], len: u64, what: &str) -> Result<(usize, serde_json::Value)> {
    let bytes = head;
    let bad = |reason: String| Error::format(SAFETENSORS, what, reason);
    let Some(n) = bytes.get(..8) else {
        return Err(bad(format!(
            "file is {len} bytes, too short for the 8-byte header length"
        )));
    };
    let n = u64::from_le_bytes(n.try_into().expect("8 bytes"));
    if n > MAX_HEADER as u64 {
        return Err(bad(format!(
            "header length field says {n} bytes, more than the {MAX_HEADER} safetensors allows"
        )));
    }
    let n = n as usize;
    let Some(header) = bytes.get(8..8 + n) else {
        return Err(bad(format!(
            "header length field says {n} bytes, past the end of the {len}-byte file (truncated?)"
        )));
    };
    let header =
        std::str::from_utf8(header).map_err(|e| bad(format!("header is not UTF-8 ({e})")))?;
    let json =
        serde_json::from_str(header).map_err(|e| bad(format!("header is not valid JSON ({e})")))?;
    Ok((n, json))
}

/// Checks the header of a whole safetensors file held in `bytes`; `what` names the file.
pub fn check(bytes: &[u8], what: &str) -> Result<()> {
    check_head(bytes, bytes.len() as u64, what)
}

/// The most bytes of a file [`check_head`] needs: the length field and the largest header.
pub const HEAD_BYTES: u64 = 8 + MAX_HEADER as u64;

/// [`check`] from the file's first bytes `head` (at least [`HEAD_BYTES`] of them, or the whole
/// file when shorter) and its length `len`: a file is judged by its header before its body is
/// read.
pub fn check_head(head: &[u8], len: u64, what: &str) -> Result<()> {
    let bad = |reason: String| Error::format(SAFETENSORS, what, reason);
    let (n, json) = parse_head(head, len, what)?;
    let serde_json::Value::Object(entries) = json else {
        return Err(bad("header is not a JSON object".into()));
    };
    let mut declared = Vec::with_capacity(entries.len());
    for (name, entry) in &entries {
        if name == "__metadata__" {
            check_metadata(entry).map_err(|r| bad(format!("__metadata__: {r}")))?;
            continue;
        }
        declared.push(check_entry(name, entry).map_err(|r| bad(format!("tensor `{name}`: {r}")))?);
    }
    let data = usize::try_from(len - 8 - n as u64)
        .map_err(|_| bad(format!("{len} bytes do not fit in memory here")))?;
    check_layout(declared, data).map_err(bad)
}

/// `__metadata__` must map strings to strings.
fn check_metadata(v: &serde_json::Value) -> std::result::Result<(), String> {
    let serde_json::Value::Object(map) = v else {
        return Err("is not a JSON object".into());
    };
    match map.iter().find(|(_, v)| !v.is_string()) {
        Some((k, _)) => Err(format!("value of `{k}` is not a string")),
        None => Ok(()),
    }
}

/// One tensor entry: dtype, shape and offsets, and that they agree.
fn check_entry(name: &str, v: &serde_json::Value) -> std::result::Result<Declared, String> {
    let obj = v
        .as_object()
        .ok_or("entry is not a JSON object with dtype, shape and data_offsets")?;
    let dtype = obj
        .get("dtype")
        .and_then(|d| d.as_str())
        .ok_or("has no string field `dtype`")?;
    let bits =
        dtype_bits(dtype).ok_or_else(|| format!("dtype `{dtype}` is not a safetensors dtype"))?;
    let shape = obj
        .get("shape")
        .and_then(|s| s.as_array())
        .ok_or("has no array field `shape`")?;
    let shape: Vec<usize> = shape
        .iter()
        .map(|d| d.as_u64().and_then(|d| usize::try_from(d).ok()))
        .collect::<Option<_>>()
        .ok_or_else(|| {
            format!("shape {shape:?} holds a value that is not a non-negative integer")
        })?;
    let offsets = obj
        .get("data_offsets")
        .and_then(|o| o.as_array())
        .filter(|o| o.len() == 2)
        .ok_or("has no field `data_offsets` of two integers")?;
    let [start, end] = [&offsets[0], &offsets[1]].map(|o| o.as_u64().map(|x| x as usize));
    let (Some(start), Some(end)) = (start, end) else {
        return Err(format!(
            "data_offsets {offsets:?} are not non-negative integers"
        ));
    };
    if end < start {
        return Err(format!(
            "data_offsets [{start}, {end}] end before they start"
        ));
    }
    let elements = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .and_then(|e| e.checked_mul(bits))
        .ok_or_else(|| format!("shape {shape:?} of {dtype} overflows a byte count"))?;
    if elements % 8 != 0 {
        return Err(format!(
            "shape {shape:?} of {dtype} does not fill whole bytes"
        ));
    }
    let size = elements / 8;
    if end - start != size {
        return Err(format!(
            "dtype {dtype} and shape {shape:?} take {size} bytes, but data_offsets \
             [{start}, {end}] span {}",
            end - start
        ));
    }
    Ok(Declared {
        name: name.to_string(),
        start,
        end,
    })
}

/// The byte ranges must tile the data section exactly: no hole, no overlap, nothing missing.
fn check_layout(mut d: Vec<Declared>, data_len: usize) -> std::result::Result<(), String> {
    d.sort_by_key(|t| (t.start, t.end));
    let mut at = 0usize;
    let mut prev: Option<&Declared> = None;
    for t in &d {
        if t.start > at {
            return Err(match prev {
                Some(p) => format!(
                    "{} bytes of the data section between tensor `{}` (ends at byte {at}) and \
                     tensor `{}` (starts at byte {}) belong to no tensor",
                    t.start - at,
                    p.name,
                    t.name,
                    t.start
                ),
                None => format!(
                    "the data section starts with {} bytes that belong to no tensor (the first, \
                     `{}`, starts at byte {})",
                    t.start, t.name, t.start
                ),
            });
        }
        if t.start < at {
            let p = prev.expect("only a later tensor can start before `at`");
            return Err(format!(
                "tensor `{}` (bytes {}..{}) overlaps tensor `{}` (bytes {}..{at})",
                t.name, t.start, t.end, p.name, p.start
            ));
        }
        at = t.end;
        prev = Some(t);
    }
    if at > data_len {
        let p = prev.expect("at > 0 needs a tensor");
        return Err(format!(
            "tensor `{}` ends at byte {at} of the data section, but the file holds only {data_len} \
             bytes of data (truncated by {} bytes?)",
            p.name,
            at - data_len
        ));
    }
    if at < data_len {
        return Err(format!(
            "{} bytes after the last tensor{} belong to no tensor (the data section is \
             {data_len} bytes, the tensors end at byte {at})",
            data_len - at,
            prev.map(|p| format!(" (`{}`)", p.name)).unwrap_or_default()
        ));
    }
    Ok(())
}
