//! Shared core of ferrox: small fixed-size vector algebra, typed errors and Krylov solvers.
//!
//! Nothing in here knows about physics; the physics crates build on it.

pub mod amg;
pub mod cells;
pub mod error;
pub mod krylov;
pub mod lsq;
pub mod quat;
pub mod sparse;
#[cfg(test)]
mod test_matrices;
pub mod vec3;

pub use error::{FerroxError, Result};
pub use vec3::{Mat3, Vec3};

/// `fn $name(args) -> ret` calling the `#[inline(always)]` function `$inner` compiled for
/// AVX2 where the CPU has it (chosen at run time), as it is otherwise. The arithmetic stays
/// the same IEEE operations in the same order (Rust never fuses a multiply and an add by
/// itself), so the results are identical with and without it; the gain is fewer
/// instructions (three-operand forms, wider moves), measured at 14 % in the DEM pair pass.
#[macro_export]
macro_rules! with_best_simd {
    (fn $name:ident($($arg:ident: $ty:ty),*) -> $ret:ty = $inner:path) => {
        fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) -> $ret {
                    $inner($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2, checked just above
                    return unsafe { avx2($($arg),*) };
                }
            }
            $inner($($arg),*)
        }
    };
}

/// [`with_best_simd`] for code that asks for fused multiply-adds: `$fused` (which may call
/// `f64::mul_add`) is compiled for AVX2 + FMA and taken where the CPU has both, `$plain`
/// (which must not: without FMA `mul_add` is a slow library call) elsewhere. The two may
/// round differently; a run on one machine always takes the same one.
#[macro_export]
macro_rules! with_best_simd_fma {
    (fn $name:ident($($arg:ident: $ty:ty),*) -> $ret:ty = $fused:path, $plain:path) => {
        fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                fn avx2_fma($($arg: $ty),*) -> $ret {
                    $fused($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU has AVX2 and FMA, checked just above
                    return unsafe { avx2_fma($($arg),*) };
                }
            }
            $plain($($arg),*)
        }
    };
}
