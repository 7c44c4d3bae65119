//! Test-only check that a Rust `#[repr(C)]` parameter struct and its WGSL twin agree byte for
//! byte.
//!
//! Every uniform struct a kernel reads is written twice: once in WGSL (`shaders/`), once in Rust
//! (the `Pod` struct cast into the uniform buffer). Nothing at build time ties the two, so a
//! field added, removed or swapped on one side only would shift every later field and the kernel
//! would read garbage without any error. [`assert_wgsl_layout!`] compares the Rust struct's size
//! and field offsets with the layout naga (the front end wgpu uses) gives the WGSL struct.

/// A WGSL struct as naga lays it out.
struct WgslStruct {
    /// Size in bytes (the struct's span).
    size: u32,
    /// Every member's name and byte offset, in declaration order.
    members: Vec<(String, u32)>,
}

/// Parses and validates the WGSL `source` with naga, lays out its types with
/// [`naga::proc::Layouter`] and returns the struct called `name`.
///
/// Panics with naga's message if the source does not parse or validate, or if it has no struct
/// of that name.
fn wgsl_struct(source: &str, name: &str) -> WgslStruct {
    let module = naga::front::wgsl::parse_str(source)
        .unwrap_or_else(|e| panic!("{}", e.emit_to_string(source)));
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::empty(),
    )
    .validate(&module)
    .unwrap_or_else(|e| panic!("{}", e.emit_to_string(source)));
    let mut layouter = naga::proc::Layouter::default();
    layouter
        .update(module.to_ctx())
        .unwrap_or_else(|e| panic!("laying out the WGSL types: {e}"));
    let (handle, ty) = module
        .types
        .iter()
        .find(|(_, ty)| ty.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("the WGSL source has no type `{name}`"));
    let naga::TypeInner::Struct { members, span } = &ty.inner else {
        panic!("WGSL type `{name}` is not a struct");
    };
    let size = layouter[handle].size;
    assert_eq!(size, *span, "WGSL `{name}`: layouter size vs struct span");
    WgslStruct {
        size,
        members: members
            .iter()
            .map(|m| (m.name.clone().unwrap_or_default(), m.offset))
            .collect(),
    }
}

/// Compares the Rust struct `name` of module `module` (`size` bytes) with the WGSL struct of the
/// same name in `source`.
///
/// `fields` holds, for every WGSL member, `(WGSL member, Rust field, Rust offset)`. Panics
/// listing every disagreement: a size or offset that differs, a mapped member the WGSL struct
/// lacks or one mapped twice, and a WGSL member with no Rust field. `module` may be the test
/// module beside the struct: its `::tests` is dropped from the struct's path in the message.
pub(crate) fn check(
    source: &str,
    module: &str,
    name: &str,
    size: usize,
    fields: &[(&str, &str, usize)],
) {
    let module = module.strip_suffix("::tests").unwrap_or(module);
    let layout = wgsl_struct(source, name);
    let mut problems = Vec::new();
    if size != layout.size as usize {
        problems.push(format!(
            "size: Rust {size} bytes, WGSL {} bytes",
            layout.size
        ));
    }
    for (i, &(member, field, offset)) in fields.iter().enumerate() {
        if fields[..i].iter().any(|&(m, _, _)| m == member) {
            problems.push(format!("WGSL member `{member}` is mapped twice"));
        }
        match layout.members.iter().find(|(wgsl, _)| wgsl == member) {
            None => problems.push(format!(
                "field `{field}`: mapped to WGSL member `{member}`, which the WGSL struct lacks"
            )),
            Some(&(_, wgsl)) if wgsl as usize != offset => problems.push(format!(
                "field `{field}`: Rust offset {offset}, WGSL member `{member}` offset {wgsl}"
            )),
            Some(_) => {}
        }
    }
    for (member, offset) in &layout.members {
        if !fields.iter().any(|&(m, _, _)| m == member) {
            problems.push(format!(
                "WGSL member `{member}` (offset {offset}) has no Rust field"
            ));
        }
    }
    assert!(
        problems.is_empty(),
        "Rust `{module}::{name}` disagrees with WGSL struct `{name}`:\n  {}",
        problems.join("\n  ")
    );
}

/// Asserts that the Rust `#[repr(C)]` struct `Name` and the WGSL struct of the same name in
/// `source` have the same size and the same offset for every member, and that every WGSL member
/// is listed: `assert_wgsl_layout!(SOURCE, Name { a, b, wgsl_c: rust_c, pad0: pad[0] })`.
///
/// A bare `member` is a Rust field of the same name; `member: field` maps a WGSL member to a
/// Rust field of another name, `member: field[i]` to element `i` of a Rust array (one Rust
/// `[u32; 2]` for two WGSL `u32`s, say). Say at the call site why the names differ.
macro_rules! assert_wgsl_layout {
    (@field $rust:ident, $member:ident) => {
        (
            stringify!($member),
            stringify!($member),
            ::std::mem::offset_of!($rust, $member),
        )
    };
    (@field $rust:ident, $member:ident : $field:ident) => {
        (
            stringify!($member),
            stringify!($field),
            ::std::mem::offset_of!($rust, $field),
        )
    };
    (@field $rust:ident, $member:ident : $field:ident [$index:literal]) => {{
        let value = <$rust as ::bytemuck::Zeroable>::zeroed();
        (
            stringify!($member),
            concat!(stringify!($field), "[", stringify!($index), "]"),
            ::std::mem::offset_of!($rust, $field) + ::std::mem::size_of_val(&value.$field[..$index]),
        )
    }};
    ($source:expr, $rust:ident { $($member:ident $(: $field:ident $([$index:literal])?)?),* $(,)? }) => {
        $crate::gpu::layout::check(
            $source,
            module_path!(),
            stringify!($rust),
            ::std::mem::size_of::<$rust>(),
            &[$($crate::gpu::layout::assert_wgsl_layout!(@field $rust, $member $(: $field $([$index])?)?)),*],
        )
    };
}

pub(crate) use assert_wgsl_layout;
