//! The transcendental activations of the networks: `exp`, `sigmoid` and
//! `tanh` in f32, as one scalar definition each that the slice forms run
//! through SIMD (the widest instruction set the CPU has, chosen at run
//! time through `pulp`).
//!
//! Why not libm: its `expf`/`tanhf` are scalar calls that dominated a
//! motion-only frame. Why the results are deterministic: every function is
//! branch-free arithmetic (selects, not jumps) whose multiply-adds are
//! written as `f32::mul_add`, which Rust defines as fused (one rounding)
//! on every target, and Rust never contracts a separate `a * b + c`. So
//! the vector lanes, the scalar tail and the scalar calls all perform the
//! same IEEE operations in the same order: the same bits for a value
//! whatever its position in a slice, the slice's length, the thread or the
//! instruction set. Inside the vectorised region `mul_add` is the FMA
//! instruction (half the operations of a multiply and an add, and a
//! shorter dependency chain); outside it, it is a call to the exactly
//! rounded `fmaf`, so hot loops call the slice forms or run in
//! [`vectorized`].
//!
//! Accuracy against the exact function (measured by the unit tests below
//! over dense grids, against f64 libm rounded as exact):
//! - [`exp`]: at most 1 ulp on `[-87.33, 88.72]`; results below the
//!   smallest normal f32 (x < -87.34) are 0, above f32::MAX (x > 88.73) +inf.
//! - [`sigmoid`]: at most 3 ulp wherever the result is a normal f32
//!   (x >= -87).
//! - [`tanh`]: at most 3 ulp everywhere (exactly +-1 for |x| >= 10, and
//!   x itself where |x| is below 2^-12, where `tanh(x)` rounds to `x`).
//!
//! NaN propagates. The contract's tolerance is 1e-4 absolute + 1e-3
//! relative, about 8,000 ulp at 1.0.

use faer::traits::pulp::{Arch, Simd, WithSimd};

/// `ln 2` split so that `n * LN2_HI` is exact for `|n| < 2^15`
/// (Cody and Waite's range reduction).
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
const LOG2_E: f32 = std::f32::consts::LOG2_E;
/// Adding and subtracting `1.5 * 2^23` rounds to the nearest integer (ties
/// to even) and leaves that integer in the low mantissa bits.
const ROUNDER: f32 = 12_582_912.0;
/// `exp` of anything below is under the smallest normal f32 (`-126 ln 2`).
const EXP_LOW: f32 = -87.336_55;
/// Inputs above saturate: `exp(89)` already overflows to +inf.
const EXP_HIGH: f32 = 89.0;
/// `tanh(x)` rounds to exactly 1 in f32 for `x` above ~9.01.
const TANH_SATURATION: f32 = 10.0;
/// Below this `tanh(x) = x` in f32 (the cubic term is under half an ulp).
const TANH_LINEAR: f32 = 1.0 / 4096.0;

/// `n = round(x / ln 2)` and the reduced argument `r = x - n ln 2`,
/// `|r| <= ln 2 / 2` (for `|x| < 2^22`; callers clamp far below).
#[inline(always)]
fn reduce(x: f32) -> (i32, f32) {
    let shifted = x * LOG2_E + ROUNDER;
    let n_int = (shifted.to_bits() as i32).wrapping_sub(ROUNDER.to_bits() as i32);
    let n = shifted - ROUNDER;
    let r = (-n).mul_add(LN2_LO, (-n).mul_add(LN2_HI, x));
    (n_int, r)
}

/// `2^n` for `n` in `-126..=127`, built from its exponent bits.
#[inline(always)]
fn power_of_two(n: i32) -> f32 {
    f32::from_bits((n.wrapping_add(127) as u32) << 23)
}

/// `(e^r - 1) / r` for `|r| <= ln 2 / 2`: the Taylor series to `r^7 / 8!`,
/// whose truncation error (`r^8 / 9!`, below 2e-10) is far under half an ulp.
#[inline(always)]
fn expm1_over_r(r: f32) -> f32 {
    const C: [f32; 8] = [
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
    ];
    let mut p = C[7];
    for &c in C[..7].iter().rev() {
        p = p.mul_add(r, c);
    }
    p
}

/// `e^x` (see the module header for accuracy and range).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let underflows = x < EXP_LOW;
    let x = if x > EXP_HIGH { EXP_HIGH } else { x };
    let x = if underflows { EXP_LOW } else { x };
    let (n, r) = reduce(x);
    // 2^128 has no f32 exponent: scale by 2^127, then double.
    let split = n > 127;
    let scale = power_of_two(if split { 127 } else { n });
    let value = r.mul_add(expm1_over_r(r), 1.0) * scale;
    let value = if split { value * 2.0 } else { value };
    if underflows {
        0.0
    } else {
        value
    }
}

/// `1 / (1 + e^-x)`.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// The hyperbolic tangent, as `u / (u + 2)` with `u = e^(2|x|) - 1`
/// computed without cancellation, then the sign of `x`.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let magnitude = x.abs();
    let y = 2.0
        * if magnitude > TANH_SATURATION {
            TANH_SATURATION
        } else {
            magnitude
        };
    // e^y - 1 = 2^n (e^r - 1) + (2^n - 1); both terms are exact scalings.
    let (n, r) = reduce(y);
    let scale = power_of_two(n);
    let u = scale.mul_add(r * expm1_over_r(r), scale - 1.0);
    let t = u / (u + 2.0);
    let t = if magnitude < TANH_LINEAR {
        magnitude
    } else {
        t
    };
    t.copysign(x)
}

/// Runs `work` compiled for the widest instruction set the CPU has, so
/// that the scalar functions above, inlined into its loops, vectorise.
/// One call covers a whole batch of work: the dispatch costs about as
/// much as a few dozen activations. `work` should be an
/// `#[inline(always)]` closure.
#[inline(always)]
pub fn vectorized<R>(work: impl FnMut() -> R) -> R {
    Arch::new().dispatch(Vectorized(work))
}

/// Calls its closure through `FnMut`, whose body is the closure's own
/// (`#[inline(always)]`) code. Handing `pulp` the closure itself calls it
/// through `FnOnce`, a shim compiled without the target features that LLVM
/// left out of line for large bodies: the work then ran as baseline SSE2.
struct Vectorized<F>(F);

impl<R, F: FnMut() -> R> WithSimd for Vectorized<F> {
    type Output = R;

    #[inline(always)]
    fn with_simd<S: Simd>(mut self, _: S) -> R {
        (self.0)()
    }
}

/// Applies `f` to every value of `x` in place, vectorised.
#[inline(always)]
fn map_in_place(x: &mut [f32], f: impl Fn(f32) -> f32) {
    vectorized(
        #[inline(always)]
        || {
            for v in x.iter_mut() {
                *v = f(*v);
            }
        },
    );
}

/// [`exp`] of every value, in place.
pub fn exp_in_place(x: &mut [f32]) {
    map_in_place(x, exp);
}

/// [`sigmoid`] of every value, in place.
pub fn sigmoid_in_place(x: &mut [f32]) {
    map_in_place(x, sigmoid);
}

/// [`tanh`] of every value, in place.
pub fn tanh_in_place(x: &mut [f32]) {
    map_in_place(x, tanh);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance from `approx` to the exact value in units of the f32 spacing
    /// at the exact value.
    fn ulps(approx: f32, exact: f64) -> f64 {
        let magnitude = exact.abs();
        let spacing = if magnitude < f64::from(f32::MIN_POSITIVE) {
            f64::from(f32::from_bits(1))
        } else {
            2f64.powi(magnitude.log2().floor() as i32 - 23)
        };
        (f64::from(approx) - exact).abs() / spacing
    }

    /// `count` evenly spaced points over `[lo, hi]`, plus `values` near zero
    /// down to 1e-30 (both signs) when the range includes 0.
    fn grid(lo: f32, hi: f32, count: usize) -> Vec<f32> {
        let mut points: Vec<f32> = (0..=count)
            .map(|k| lo + (hi - lo) * (k as f32 / count as f32))
            .collect();
        if lo < 0.0 && hi > 0.0 {
            let mut tiny = 1e-30f32;
            while tiny < 1.0 {
                points.extend([tiny, -tiny]);
                tiny *= 1.07;
            }
        }
        points
    }

    /// The largest error in ulp over `points` and where it occurs.
    fn worst(points: &[f32], f: fn(f32) -> f32, exact: fn(f64) -> f64) -> (f64, f32) {
        let worst = points
            .iter()
            .map(|&x| (ulps(f(x), exact(f64::from(x))), x))
            .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
        eprintln!("worst error {:.3} ulp at {}", worst.0, worst.1);
        worst
    }

    #[test]
    fn exp_is_within_one_ulp() {
        let (err, at) = worst(&grid(-87.33, 88.72, 2_000_000), exp, f64::exp);
        assert!(err <= 1.0, "{err} ulp at {at}");
    }

    #[test]
    fn sigmoid_is_within_three_ulp() {
        let exact = |x: f64| 1.0 / (1.0 + (-x).exp());
        let (err, at) = worst(&grid(-87.0, 30.0, 2_000_000), sigmoid, exact);
        assert!(err <= 3.0, "{err} ulp at {at}");
    }

    #[test]
    fn tanh_is_within_three_ulp() {
        let (err, at) = worst(&grid(-12.0, 12.0, 2_000_000), tanh, f64::tanh);
        assert!(err <= 3.0, "{err} ulp at {at}");
    }

    #[test]
    fn limits_and_special_values() {
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-100.0), 0.0);
        assert_eq!(exp(89.0), f32::INFINITY);
        assert_eq!(exp(1e30), f32::INFINITY);
        assert_eq!(sigmoid(0.0), 0.5);
        assert_eq!(sigmoid(100.0), 1.0);
        assert_eq!(sigmoid(-1e30), 0.0);
        assert_eq!(tanh(0.0).to_bits(), 0.0f32.to_bits());
        assert_eq!(tanh(-0.0).to_bits(), (-0.0f32).to_bits());
        assert_eq!(tanh(50.0), 1.0);
        assert_eq!(tanh(-1e30), -1.0);
        assert!(exp(f32::NAN).is_nan());
        assert!(sigmoid(f32::NAN).is_nan());
        assert!(tanh(f32::NAN).is_nan());
    }

    /// The vectorised slice forms give the scalar function's bits at every
    /// position, for lengths that exercise full vectors and scalar tails.
    #[test]
    fn slice_forms_match_the_scalar_bits() {
        let values = grid(-95.0, 95.0, 100_003);
        type SliceAndScalar = (fn(&mut [f32]), fn(f32) -> f32);
        let cases: [SliceAndScalar; 3] = [
            (exp_in_place, exp),
            (sigmoid_in_place, sigmoid),
            (tanh_in_place, tanh),
        ];
        for (slice_form, scalar) in cases {
            for len in [1, 7, 16, 33, values.len()] {
                for start in [0, 3] {
                    let mut v = values[start..start + len.min(values.len() - start)].to_vec();
                    let expected: Vec<u32> = v.iter().map(|&x| scalar(x).to_bits()).collect();
                    slice_form(&mut v);
                    let got: Vec<u32> = v.iter().map(|x| x.to_bits()).collect();
                    assert_eq!(got, expected, "length {len} from {start}");
                }
            }
        }
    }
}
