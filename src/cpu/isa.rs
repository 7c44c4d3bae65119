//! Which instruction-set family the CPU kernels run with, chosen once at run time from what
//! the CPU reports ([`Isa::detected`]): AVX-512F, AVX2 with FMA, or the portable code. The
//! portable path can be forced (`VERTIFORMER_CPU_KERNELS=portable`, or `avx2` to stay off
//! AVX-512), so that one machine tests every family it has; a family the CPU lacks is never
//! picked, whatever the variable says.

use std::sync::OnceLock;

use crate::named::Named;

/// The environment variable that caps the kernel family (`portable`, `avx2`, `avx512`).
pub const KERNELS_ENV: &str = "VERTIFORMER_CPU_KERNELS";

/// A kernel family, from the most portable up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Isa {
    /// Plain Rust (the `gemm` crate for the products): any CPU.
    Portable,
    /// x86-64 with AVX2 and FMA.
    Avx2,
    /// x86-64 with AVX-512F (and AVX2, FMA).
    Avx512,
}

impl Named for Isa {
    const WHAT: &'static str = "CPU kernel families";
    const ALL: &'static [Isa] = &[Isa::Portable, Isa::Avx2, Isa::Avx512];
    fn name(self) -> &'static str {
        match self {
            Isa::Portable => "portable",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }
}

crate::named!(Isa);

impl Isa {
    /// The best family this CPU has.
    pub fn supported() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 = std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma");
            if avx2 && std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if avx2 {
                return Isa::Avx2;
            }
        }
        Isa::Portable
    }

    /// The family the kernels run with: [`Isa::supported`], capped by [`KERNELS_ENV`] when it
    /// names a family (an unknown value is ignored with a note on stderr). Decided once per
    /// process.
    pub fn detected() -> Isa {
        static ISA: OnceLock<Isa> = OnceLock::new();
        *ISA.get_or_init(|| {
            let best = Isa::supported();
            match std::env::var(KERNELS_ENV) {
                Ok(v) => match v.parse::<Isa>() {
                    Ok(cap) => best.min(cap),
                    Err(e) => {
                        eprintln!("note: {KERNELS_ENV}: {e}; using {best}");
                        best
                    }
                },
                Err(_) => best,
            }
        })
    }

    /// Whether the bf16 products can run: the AVX-512 family is in use and the CPU reports
    /// AVX512-BF16 (`vdpbf16ps`).
    pub fn has_bf16() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            Isa::detected() == Isa::Avx512 && std::arch::is_x86_feature_detected!("avx512bf16")
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    }

    /// [`Isa::features`] as `avx2 yes, fma yes, …`.
    pub fn feature_list() -> String {
        let f: Vec<String> = Isa::features()
            .iter()
            .map(|(f, has)| format!("{f} {}", if *has { "yes" } else { "no" }))
            .collect();
        f.join(", ")
    }

    /// The CPU features the dispatch looks at, as `name: yes/no` pairs (for `info`).
    pub fn features() -> Vec<(&'static str, bool)> {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            vec![
                ("avx2", has!("avx2")),
                ("fma", has!("fma")),
                ("avx512f", has!("avx512f")),
                ("avx512bf16", has!("avx512bf16")),
            ]
        }
        #[cfg(not(target_arch = "x86_64"))]
        Vec::new()
    }
}

/// Defines `fn NAME(args) -> R` that runs the `#[inline(always)]` function `INNER` compiled for
/// the detected family ([`Isa::detected`]): the same code, so the same results, vectorised with
/// AVX-512 or AVX2+FMA where the CPU has them (and `f32::mul_add` a single instruction instead
/// of a call into libm's `fmaf`).
macro_rules! isa_dispatch {
    ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? => $inner:path) => {
        $(#[$doc])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                fn avx512($($arg: $ty),*) $(-> $ret)? {
                    $inner($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) $(-> $ret)? {
                    $inner($($arg),*)
                }
                match $crate::cpu::isa::Isa::detected() {
                    // SAFETY: `detected` picks only a family whose features the CPU reports.
                    $crate::cpu::isa::Isa::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above.
                    $crate::cpu::isa::Isa::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::cpu::isa::Isa::Portable => {}
                }
            }
            $inner($($arg),*)
        }
    };
}
pub(crate) use isa_dispatch;
