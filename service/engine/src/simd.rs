//! The one SIMD dispatch scheme of the pixel kernels: std's `#[target_feature]` functions,
//! picked at run time from the CPU's features ([`tier`], checked once).
//!
//! Two kinds of kernel use it. Hand-written AVX2 kernels are `#[target_feature(enable =
//! "avx2")]` functions behind a safe wrapper that asserts [`avx2`] (their callers check it
//! first). Loops the compiler vectorises are wrapped in [`multiversioned!`], which compiles
//! the same body once per [`Tier`] and calls the best one the CPU has.
//!
//! Why this scheme and not a proc macro (the `multiversion` crate did the second kind): the
//! intrinsics need `#[target_feature]` functions and a run-time check in any case, so with
//! the same two for the vectorised loops there is one scheme, one list of tiers and one
//! cached check, from std alone. Every copy computes the same bits as the portable body (no
//! fast-math: the compiler neither reorders nor fuses float operations), which stays beside
//! each kernel as its definition; the tests compare the vector paths with it.

#[cfg(target_arch = "x86_64")]
use std::sync::atomic::{AtomicU8, Ordering};

/// The instruction sets [`multiversioned!`] compiles a loop for, best last.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Tier {
    /// The target's baseline (x86-64: SSE2).
    Baseline = 1,
    /// SSE4.1 + POPCNT (`floor` and `count_ones` in one instruction each).
    Sse41,
    /// AVX2 + FMA + POPCNT.
    Avx2,
    /// AVX-512 F/BW/VL with AVX2 + FMA + POPCNT.
    Avx512,
    /// [`Tier::Avx512`] + VPOPCNTDQ (vector popcount).
    Avx512Popcnt,
}

/// The best tier this CPU runs (detected on the first call, then read from a cache: one
/// relaxed load, inlined into each dispatch).
#[inline]
pub(crate) fn tier() -> Tier {
    #[cfg(target_arch = "x86_64")]
    {
        match TIER.load(Ordering::Relaxed) {
            1 => Tier::Baseline,
            2 => Tier::Sse41,
            3 => Tier::Avx2,
            4 => Tier::Avx512,
            5 => Tier::Avx512Popcnt,
            _ => detect_and_keep(),
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    Tier::Baseline
}

/// [`tier`]'s cache (0: not detected yet).
#[cfg(target_arch = "x86_64")]
static TIER: AtomicU8 = AtomicU8::new(0);

/// [`tier`]'s first call: detects the tier and caches it (out of line, so that the cached
/// path stays small).
#[cfg(target_arch = "x86_64")]
#[cold]
#[inline(never)]
fn detect_and_keep() -> Tier {
    let tier = detect();
    TIER.store(tier as u8, Ordering::Relaxed);
    tier
}

#[cfg(target_arch = "x86_64")]
fn detect() -> Tier {
    use std::arch::is_x86_feature_detected as has;
    let sse41 = has!("sse4.1") && has!("popcnt");
    let avx2 = sse41 && has!("avx2") && has!("fma");
    let avx512 = avx2 && has!("avx512f") && has!("avx512bw") && has!("avx512vl");
    if avx512 && has!("avx512vpopcntdq") {
        Tier::Avx512Popcnt
    } else if avx512 {
        Tier::Avx512
    } else if avx2 {
        Tier::Avx2
    } else if sse41 {
        Tier::Sse41
    } else {
        Tier::Baseline
    }
}

/// Whether the hand-written AVX2 kernels may run on this CPU.
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// A free function whose body the compiler vectorises, compiled once per [`Tier`] and
/// dispatched at run time to the best the CPU has (the same bits from each). Takes one `fn`
/// item (attributes, const generics, arguments bound to a name or a tuple of names) and keeps
/// its signature.
macro_rules! multiversioned {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident $(<$(const $g:ident: $gt:ty),+ $(,)?>)?
            ($($arg:tt: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block
    ) => {
        $(#[$attr])*
        #[allow(unsafe_code)] // calls the copy for the CPU's features, once checked
        $vis fn $name $(<$(const $g: $gt),+>)? ($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn portable $(<$(const $g: $gt),+>)? ($($arg: $ty),*) $(-> $ret)? $body

            #[cfg(target_arch = "x86_64")]
            {
                use $crate::simd::Tier;
                #[allow(clippy::too_many_arguments)]
                #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx2,fma,popcnt,sse4.1")]
                fn avx512_popcnt $(<$(const $g: $gt),+>)? ($($arg: $ty),*) $(-> $ret)? {
                    portable $(::<$($g),+>)? ($($arg),*)
                }
                #[allow(clippy::too_many_arguments)]
                #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2,fma,popcnt,sse4.1")]
                fn avx512 $(<$(const $g: $gt),+>)? ($($arg: $ty),*) $(-> $ret)? {
                    portable $(::<$($g),+>)? ($($arg),*)
                }
                #[allow(clippy::too_many_arguments)]
                #[target_feature(enable = "avx2,fma,popcnt,sse4.1")]
                fn avx2 $(<$(const $g: $gt),+>)? ($($arg: $ty),*) $(-> $ret)? {
                    portable $(::<$($g),+>)? ($($arg),*)
                }
                #[allow(clippy::too_many_arguments)]
                #[target_feature(enable = "sse4.1,popcnt")]
                fn sse41 $(<$(const $g: $gt),+>)? ($($arg: $ty),*) $(-> $ret)? {
                    portable $(::<$($g),+>)? ($($arg),*)
                }
                // The baseline copy out of line too, so that a caller inlining the dispatch
                // does not also take in a body it will not run.
                #[inline(never)]
                #[allow(clippy::too_many_arguments)]
                fn baseline $(<$(const $g: $gt),+>)? ($($arg: $ty),*) $(-> $ret)? {
                    portable $(::<$($g),+>)? ($($arg),*)
                }
                match $crate::simd::tier() {
                    // SAFETY: the CPU has the tier's features (`tier` detected them).
                    Tier::Avx512Popcnt => return unsafe { avx512_popcnt $(::<$($g),+>)? ($($arg),*) },
                    // SAFETY: as above.
                    Tier::Avx512 => return unsafe { avx512 $(::<$($g),+>)? ($($arg),*) },
                    // SAFETY: as above.
                    Tier::Avx2 => return unsafe { avx2 $(::<$($g),+>)? ($($arg),*) },
                    // SAFETY: as above.
                    Tier::Sse41 => return unsafe { sse41 $(::<$($g),+>)? ($($arg),*) },
                    Tier::Baseline => return baseline $(::<$($g),+>)? ($($arg),*),
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            portable $(::<$($g),+>)? ($($arg),*)
        }
    };
}
pub(crate) use multiversioned;

#[cfg(test)]
mod tests {
    #[test]
    fn the_tier_is_detected_once_and_kept() {
        let first = super::tier();
        assert_eq!(super::tier(), first);
        #[cfg(target_arch = "x86_64")]
        assert_eq!(first >= super::Tier::Avx2, super::detect() >= super::Tier::Avx2);
    }
}
