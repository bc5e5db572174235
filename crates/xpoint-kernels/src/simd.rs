//! Which vector instruction sets the kernels may use: those the CPU has, unless vectors are
//! turned off, by `XPOINT_SIMD=off` in the environment (read once) or by [`set_enabled`]. With
//! them off every kernel takes its scalar path, so the two paths can be compared on any CPU
//! that has the vector one. Every dispatch in xpoint asks here, never the CPU directly.

use std::sync::atomic::{AtomicU8, Ordering};

const UNSET: u8 = 0;
const ON: u8 = 1;
const OFF: u8 = 2;

static STATE: AtomicU8 = AtomicU8::new(UNSET);

/// Whether vector paths may run (the environment's `XPOINT_SIMD`, unless [`set_enabled`]
/// said otherwise).
pub fn enabled() -> bool {
    match STATE.load(Ordering::Relaxed) {
        ON => true,
        OFF => false,
        _ => {
            let off = std::env::var("XPOINT_SIMD")
                .is_ok_and(|v| matches!(v.to_ascii_lowercase().as_str(), "off" | "0" | "false"));
            STATE.store(if off { OFF } else { ON }, Ordering::Relaxed);
            !off
        }
    }
}

/// Turns vector paths on or off for the whole process (the CPU's features still decide
/// which vector paths exist).
pub fn set_enabled(on: bool) {
    STATE.store(if on { ON } else { OFF }, Ordering::Relaxed);
}

macro_rules! feature {
    ($(#[$doc:meta])* $name:ident, $($f:tt),+) => {
        $(#[$doc])*
        #[inline]
        pub fn $name() -> bool {
            #[cfg(target_arch = "x86_64")]
            {
                enabled() $(&& std::arch::is_x86_feature_detected!($f))+
            }
            #[cfg(not(target_arch = "x86_64"))]
            {
                false
            }
        }
    };
}

feature!(
    /// AVX2 with FMA.
    avx2_fma, "avx2", "fma"
);
feature!(
    /// AVX2.
    avx2, "avx2"
);
feature!(
    /// AVX-512 F.
    avx512f, "avx512f"
);
feature!(
    /// AVX-512 BW (with F).
    avx512bw, "avx512f", "avx512bw"
);
feature!(
    /// AVX-512 F, VL and BW.
    avx512_f_vl_bw, "avx512f", "avx512vl", "avx512bw"
);
