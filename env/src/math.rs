//! The simulation's own elementary functions: `exp`, `tanh` and `sin_cos`, accurate to about
//! one ulp (property-tested against the platform's libm below).
//!
//! Why not libm's: a batch of rollouts advanced in lockstep on SIMD lanes must give the same
//! bits as a rollout run alone, and libm is scalar and opaque (its results may differ between
//! libm versions, and no vector version is promised to agree with it). These functions are plain
//! arithmetic in one fixed order (no fused multiply-add, no table), and where they branch, each
//! branch is one formula, so a vector version can compute every branch and select per lane: the
//! same formula runs on one `f64` or on every lane of a vector, and a lane gives the bits the
//! scalar call gives. They take fewer instructions than glibc's, but without FMA or tables
//! they are slower along a chain of dependent operations (exp about twice glibc's latency), which
//! is what the simulation's tick is (`BENCHMARKS.md`).
//!
//! The formulas are fdlibm's (Sun Microsystems, 1993; as kept in musl): exp by Cody–Waite
//! reduction and fdlibm's rational correction, sin/cos by a two-step Cody–Waite reduction by π/2
//! with a tail and fdlibm's kernels, tanh by Cephes' rational approximation below 0.625 and
//! 1 − 2/(e^{2|x|} + 1) above. `sin_cos` hands |x| > 2²⁰·π/2 to libm, where the two-step
//! reduction would lose accuracy; no simulated angle gets there (the rollouts stop long before:
//! `sim.max_velocity`).

// The coefficients are written with the digits fdlibm and Cephes publish, so that they can be
// checked against those sources; each rounds to the f64 the algorithms were designed with.
#![allow(clippy::excessive_precision)]

/// e^x, within 1 ulp of the exact value for every finite x; +∞ above ≈ 709.78, 0 below ≈ −745.13,
/// NaN for NaN.
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    const OVERFLOW: f64 = 7.097_827_128_933_839_730_96e2;
    const UNDERFLOW: f64 = -7.451_332_191_019_412_076_23e2;
    // Not clamped: beyond [UNDERFLOW, OVERFLOW] k and the scalings are garbage, and the two
    // selects at the end replace them; NaN stays NaN through every step.
    let (y, kf) = exp_reduced(x);
    // 2^k in two factors, so a result in the subnormal range is rounded once, at the end.
    // ⌊k/2⌋, rounded like k (exactly: every term is a small multiple of 1/4); `floor` would be
    // a libm call without SSE4.1.
    let k1 = ((0.5 * kf - 0.25) + SHIFT) - SHIFT;
    let e = y * pow2(k1) * pow2(kf - k1);
    let e = if x > OVERFLOW { f64::INFINITY } else { e };
    if x < UNDERFLOW { 0.0 } else { e }
}

/// [`exp`] for |x| ≤ 708 (garbage beyond; NaN stays NaN), with the same bits: there k is within
/// [−1021, 1021] and y·2^k is a normal number, so one exact scaling gives what the two do. It
/// is a multiplication and two selects shorter, which counts where an exponential sits on a
/// chain of dependent operations (the friction tanh in every RK4 stage, the RBF factors).
#[inline(always)]
pub(crate) fn exp_normal(x: f64) -> f64 {
    let (y, kf) = exp_reduced(x);
    y * pow2(kf)
}

/// e^x = y·2^k with k = round(x / ln 2) and y = e^r, |r| ≤ ln 2 / 2 (fdlibm's reduction and
/// rational correction); returns (y, k).
#[inline(always)]
fn exp_reduced(x: f64) -> (f64, f64) {
    const LN2_HI: f64 = 6.931_471_803_691_238_164_90e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;
    const INV_LN2: f64 = std::f64::consts::LOG2_E;
    const P1: f64 = 1.666_666_666_666_660_190_37e-1;
    const P2: f64 = -2.777_777_777_701_559_338_42e-3;
    const P3: f64 = 6.613_756_321_437_934_361_17e-5;
    const P4: f64 = -1.653_390_220_546_525_153_90e-6;
    const P5: f64 = 4.138_136_797_057_238_460_39e-8;
    let kf = (x * INV_LN2 + SHIFT) - SHIFT; // round to nearest (for |x/ln 2| < 2⁵¹)
    let hi = x - kf * LN2_HI;
    let lo = kf * LN2_LO;
    let r = hi - lo;
    let z = r * r;
    let c = r - z * (P1 + z * (P2 + z * (P3 + z * (P4 + z * P5))));
    (1.0 - ((lo - (r * c) / (2.0 - c)) - hi), kf)
}

/// 1.5·2⁵²: adding and removing it rounds |x| < 2⁵¹ to an integer, and the sum's low mantissa
/// bits then hold that integer (two's complement), which is how the integers below are read
/// without a float-to-integer conversion (AVX2 has no vector one).
const SHIFT: f64 = 6_755_399_441_055_744.0;

/// 2^k for an integer-valued k in [−1022, 1023], from the bits of k + [`SHIFT`].
#[inline(always)]
fn pow2(k: f64) -> f64 {
    let k = (k + SHIFT).to_bits().wrapping_sub(SHIFT.to_bits());
    f64::from_bits(k.wrapping_add(1023) << 52)
}

/// tanh x, within 2 ulp; ±1 for ±∞, NaN for NaN, and the sign of x kept (tanh(−0) = −0).
#[inline]
pub fn tanh(x: f64) -> f64 {
    let a = x.abs();
    // Three cases by |x|, each one formula: [`tanh_select`] computes them all and selects, with
    // the same bits. Branching here skips the exponential where the friction term lives most of
    // the time (|q̇/ε| > 22), which is what makes this as fast as libm's tanh.
    let t = if a < TANH_SMALL {
        tanh_small(a)
    } else if a > TANH_SATURATED {
        1.0
    } else {
        tanh_large(a)
    };
    t.copysign(x)
}

/// [`tanh`] with every case computed and one selected: the same bits, without branches, for
/// loops over SIMD lanes (where a branch would stop the loop from vectorising).
#[inline(always)]
pub fn tanh_select(x: f64) -> f64 {
    let a = x.abs();
    let t = if a > TANH_SATURATED { 1.0 } else { tanh_large(a) };
    let t = if a < TANH_SMALL { tanh_small(a) } else { t };
    t.copysign(x)
}

/// Below this |x|, tanh's rational approximation.
const TANH_SMALL: f64 = 0.625;

/// Above this |x|, tanh is 1: 1 − tanh < 2⁻⁶³ there, and [`tanh_large`] would round to 1 as well.
const TANH_SATURATED: f64 = 22.0;

/// Cephes: tanh a = a + a·z·P(z)/Q(z), z = a², for 0 ≤ a < [`TANH_SMALL`].
#[inline(always)]
fn tanh_small(a: f64) -> f64 {
    const P0: f64 = -9.643_991_794_250_522_386_28e-1;
    const P1: f64 = -9.928_772_310_019_185_865_64e1;
    const P2: f64 = -1.614_687_684_417_084_479_52e3;
    const Q0: f64 = 1.128_116_784_916_329_314_02e2;
    const Q1: f64 = 2.235_488_390_601_004_485_83e3;
    const Q2: f64 = 4.844_063_053_251_254_860_48e3;
    let z = a * a;
    a + a * (z * ((P0 * z + P1) * z + P2) / (((z + Q0) * z + Q1) * z + Q2))
}

/// tanh a = 1 − 2/(e^{2a} + 1) for [`TANH_SMALL`] ≤ a ≤ [`TANH_SATURATED`] (NaN stays NaN;
/// garbage above, where both callers select 1).
#[inline(always)]
fn tanh_large(a: f64) -> f64 {
    1.0 - 2.0 / (exp_normal(2.0 * a) + 1.0)
}

/// [`tanh`] of every lane. Where every lane is saturated (|x| > 22, where the friction term
/// lives most of the time) it is ±1 without computing the other cases; otherwise
/// [`tanh_select`] on every lane. The same bits as one call per lane.
#[inline(always)]
pub fn tanh_lanes<const N: usize>(x: &[f64; N]) -> [f64; N] {
    let mut out = [0.0; N];
    if x.iter().all(|x| x.abs() > TANH_SATURATED) {
        for l in 0..N {
            out[l] = 1.0f64.copysign(x[l]);
        }
    } else {
        for l in 0..N {
            out[l] = tanh_select(x[l]);
        }
    }
    out
}

/// (sin x, cos x), each within 1 ulp for |x| ≤ 2²⁰·π/2 (libm's beyond); NaN for ±∞ and NaN.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if x.abs() <= SMALL_ANGLE {
        // Here n = 0 and the reduction of [`sin_cos_reduced`] gives y0 = x, y1 = +0 exactly, so
        // the kernels alone give its bits, some thirty cycles of dependent operations sooner
        // (a joint angle's sin and cos start every RK4 step).
        return (kernel_sin(x, 0.0), kernel_cos(x, 0.0));
    }
    if x.abs() > REDUCTION_LIMIT {
        return libm_sin_cos(x);
    }
    sin_cos_reduced(x)
}

/// Up to this |x|, below π/4 (|x|·2/π < 0.49976), [`sin_cos`] skips the reduction.
const SMALL_ANGLE: f64 = 0.785;

/// Above this, [`sin_cos`] defers to libm.
pub const REDUCTION_LIMIT: f64 = 1_647_099.0; // ≈ 2²⁰·π/2

#[cold]
#[inline(never)]
fn libm_sin_cos(x: f64) -> (f64, f64) {
    x.sin_cos()
}

/// sin and cos for |x| ≤ [`REDUCTION_LIMIT`], branch-free (garbage beyond it: see
/// [`sin_cos_lanes`]).
#[inline(always)]
fn sin_cos_reduced(x: f64) -> (f64, f64) {
    const INV_PIO2: f64 = std::f64::consts::FRAC_2_PI;
    // π/2 in two parts of 33 bits (n·PIO2_1 and n·PIO2_2 are exact for |n| < 2²⁰) and a tail.
    const PIO2_1: f64 = 1.570_796_326_734_125_614_17;
    const PIO2_2: f64 = 6.077_100_506_303_965_976_60e-11;
    const PIO2_2T: f64 = 2.022_266_248_795_950_631_54e-21;

    let shifted = x * INV_PIO2 + SHIFT;
    let n = shifted - SHIFT;
    // x − n·π/2 as y0 + y1, with π/2 = PIO2_1 + PIO2_2 + PIO2_2T: fdlibm's second reduction
    // step, which it takes only when the first (π/2 = PIO2_1 + PIO2_1T) cancels; taking it
    // always is as accurate and keeps the function branch-free.
    let t = x - n * PIO2_1;
    let w = n * PIO2_2;
    let r = t - w;
    let w = n * PIO2_2T - ((t - r) - w);
    let y0 = r - w;
    let y1 = (r - y0) - w;
    let s = kernel_sin(y0, y1);
    let c = kernel_cos(y0, y1);
    // The quadrant n mod 4, from the low bits of the shifted sum (see [`SHIFT`]).
    let q = shifted.to_bits() & 3;
    let (sin, cos) = if q & 1 == 0 { (s, c) } else { (c, -s) };
    if q & 2 == 0 { (sin, cos) } else { (-sin, -cos) }
}

/// [`sin_cos`] of every lane: the branch-free reduction on all lanes (a loop that vectorises),
/// then libm for the rare lane beyond [`REDUCTION_LIMIT`]. The same bits as one call per lane.
#[inline(always)]
pub fn sin_cos_lanes<const N: usize>(x: &[f64; N]) -> ([f64; N], [f64; N]) {
    let (mut s, mut c) = ([0.0; N], [0.0; N]);
    for l in 0..N {
        (s[l], c[l]) = sin_cos_reduced(x[l]);
    }
    for l in 0..N {
        if x[l].abs() > REDUCTION_LIMIT {
            (s[l], c[l]) = libm_sin_cos(x[l]);
        }
    }
    (s, c)
}

/// sin(x + y) for |x| ≤ π/4, |y| ≤ ulp(x)/2 (fdlibm's `__kernel_sin`, musl's form).
#[inline(always)]
fn kernel_sin(x: f64, y: f64) -> f64 {
    const S1: f64 = -1.666_666_666_666_663_243_48e-1;
    const S2: f64 = 8.333_333_333_322_489_461_24e-3;
    const S3: f64 = -1.984_126_982_985_794_931_34e-4;
    const S4: f64 = 2.755_731_370_707_006_767_89e-6;
    const S5: f64 = -2.505_076_025_340_686_341_95e-8;
    const S6: f64 = 1.589_690_995_211_550_102_21e-10;
    let z = x * x;
    let w = z * z;
    let r = S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6);
    let v = z * x;
    x - ((z * (0.5 * y - v * r) - y) - v * S1)
}

/// cos(x + y) for |x| ≤ π/4, |y| ≤ ulp(x)/2 (fdlibm's `__kernel_cos`, musl's form).
#[inline(always)]
fn kernel_cos(x: f64, y: f64) -> f64 {
    const C1: f64 = 4.166_666_666_666_660_190_37e-2;
    const C2: f64 = -1.388_888_888_887_410_957_49e-3;
    const C3: f64 = 2.480_158_728_947_672_941_78e-5;
    const C4: f64 = -2.755_731_435_139_066_330_35e-7;
    const C5: f64 = 2.087_572_321_298_174_827_90e-9;
    const C6: f64 = -1.135_964_755_778_819_482_65e-11;
    let z = x * x;
    let w = z * z;
    let r = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    w + (((1.0 - w) - hz) + (z * r - x * y))
}

#[cfg(test)]
mod tests {
    // Special values are exact by definition: compared exactly.
    #![allow(clippy::float_cmp)]

    use super::*;
    use proptest::prelude::*;

    /// |a − b| in units of the last place of b (0 when both are the same non-finite value).
    fn ulps(a: f64, b: f64) -> f64 {
        if a == b || (a.is_nan() && b.is_nan()) {
            return 0.0;
        }
        if !a.is_finite() || !b.is_finite() {
            return f64::INFINITY;
        }
        // ulp(b): the gap above |b| (the smallest subnormal for b = 0).
        let m = b.abs();
        let ulp = f64::from_bits(m.to_bits() + 1) - m;
        (a - b).abs() / ulp
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20_000))]

        #[test]
        fn exp_within_one_ulp_of_libm(x in -745.2f64..709.8) {
            prop_assert!(ulps(exp(x), x.exp()) <= 1.0, "exp({x:e}) = {:e}, libm {:e}", exp(x), x.exp());
        }

        #[test]
        fn exp_within_one_ulp_near_zero(x in -1.0f64..1.0, e in -30i32..0) {
            let x = x * 2f64.powi(e);
            prop_assert!(ulps(exp(x), x.exp()) <= 1.0, "exp({x:e})");
        }

        #[test]
        fn tanh_within_two_ulp_of_libm(x in -25.0f64..25.0) {
            prop_assert!(ulps(tanh(x), x.tanh()) <= 2.0, "tanh({x:e}) = {:e}, libm {:e}", tanh(x), x.tanh());
        }

        #[test]
        fn tanh_within_two_ulp_near_zero(x in -1.0f64..1.0, e in -60i32..0) {
            let x = x * 2f64.powi(e);
            prop_assert!(ulps(tanh(x), x.tanh()) <= 2.0, "tanh({x:e})");
        }

        #[test]
        fn sin_cos_within_one_ulp_of_libm(x in -REDUCTION_LIMIT..REDUCTION_LIMIT) {
            let (s, c) = sin_cos(x);
            prop_assert!(ulps(s, x.sin()) <= 1.0, "sin({x:e}) = {s:e}, libm {:e}", x.sin());
            prop_assert!(ulps(c, x.cos()) <= 1.0, "cos({x:e}) = {c:e}, libm {:e}", x.cos());
        }

        #[test]
        fn sin_cos_within_one_ulp_for_joint_angles(x in -20.0f64..20.0) {
            let (s, c) = sin_cos(x);
            prop_assert!(ulps(s, x.sin()) <= 1.0, "sin({x:e})");
            prop_assert!(ulps(c, x.cos()) <= 1.0, "cos({x:e})");
        }

        #[test]
        fn sin_cos_near_multiples_of_half_pi(n in -10_000i64..10_000, d in -1e-6f64..1e-6) {
            // The reduction's hard cases: x close to n·π/2, where sin or cos is near zero.
            let x = n as f64 * std::f64::consts::FRAC_PI_2 + d;
            let (s, c) = sin_cos(x);
            prop_assert!(ulps(s, x.sin()) <= 1.0, "sin({x:e}) = {s:e}, libm {:e}", x.sin());
            prop_assert!(ulps(c, x.cos()) <= 1.0, "cos({x:e}) = {c:e}, libm {:e}", x.cos());
        }
    }

    /// Bit patterns of every kind (finite of any exponent, subnormal, ±0, ±∞, NaN) and the
    /// ranges the simulation uses, for the lane functions' bit-for-bit checks.
    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            any::<u64>().prop_map(f64::from_bits),
            -30.0f64..30.0,
            -1e-3f64..1e-3,
            -2e6f64..2e6,
            Just(22.0),
            Just(0.625),
            Just(-0.0),
            Just(f64::INFINITY),
            Just(f64::NAN),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4_000))]

        /// The lane versions are the scalar functions' bits, lane by lane, for any input.
        #[test]
        fn lane_versions_give_the_scalar_bits(x in proptest::array::uniform8(any_f64())) {
            let (s, c) = sin_cos_lanes(&x);
            let t = tanh_lanes(&x);
            for l in 0..8 {
                let (s1, c1) = sin_cos(x[l]);
                prop_assert_eq!(s[l].to_bits(), s1.to_bits(), "sin({:e})", x[l]);
                prop_assert_eq!(c[l].to_bits(), c1.to_bits(), "cos({:e})", x[l]);
                prop_assert_eq!(tanh_select(x[l]).to_bits(), tanh(x[l]).to_bits(), "tanh({:e})", x[l]);
                prop_assert_eq!(t[l].to_bits(), tanh(x[l]).to_bits(), "tanh_lanes({:e})", x[l]);
            }
            // Every lane saturated: the shortcut of `tanh_lanes`.
            let big = x.map(|x| if x.is_nan() { 30.0 } else { x.signum() * (22.5 + x.abs()) });
            let t = tanh_lanes(&big);
            for l in 0..8 {
                prop_assert_eq!(t[l].to_bits(), tanh(big[l]).to_bits(), "tanh_lanes({:e})", big[l]);
            }
        }
    }

    /// [`exp`] as first written (clamped argument), the bits the shortened forms must keep.
    fn exp_as_written(x: f64) -> f64 {
        let xc = x.clamp(-746.0, 710.0);
        let (y, kf) = exp_reduced(xc);
        let k1 = ((0.5 * kf - 0.25) + SHIFT) - SHIFT;
        let e = y * pow2(k1) * pow2(kf - k1);
        let e = if x > 7.097_827_128_933_839_730_96e2 { f64::INFINITY } else { e };
        if x < -7.451_332_191_019_412_076_23e2 { 0.0 } else { e }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20_000))]

        /// The shortcuts change no bit: `exp` without the clamp, `exp_normal` in its range,
        /// `tanh_large` with it, `sin_cos` without the reduction at small angles.
        #[test]
        fn shortcuts_keep_the_bits(x in any_f64(), small in -SMALL_ANGLE..=SMALL_ANGLE, e in -1100.0f64..1100.0) {
            for x in [x, e, small] {
                prop_assert_eq!(exp(x).to_bits(), exp_as_written(x).to_bits(), "exp({:e})", x);
                if x.abs() <= 708.0 || x.is_nan() {
                    prop_assert_eq!(exp_normal(x).to_bits(), exp_as_written(x).to_bits(), "exp_normal({:e})", x);
                }
                let a = x.abs();
                if (TANH_SMALL..=TANH_SATURATED).contains(&a) || a.is_nan() {
                    let t = 1.0 - 2.0 / (exp_as_written(2.0 * a) + 1.0);
                    prop_assert_eq!(tanh_large(a).to_bits(), t.to_bits(), "tanh_large({:e})", a);
                }
            }
            let (s, c) = sin_cos(small);
            let ([sl], [cl]) = sin_cos_lanes(&[small]);
            prop_assert_eq!((s.to_bits(), c.to_bits()), (sl.to_bits(), cl.to_bits()), "sin_cos({:e})", small);
        }
    }

    #[test]
    fn shortcut_edges_keep_the_bits() {
        let edges = [0.0, -0.0, SMALL_ANGLE, -SMALL_ANGLE, f64::from_bits(SMALL_ANGLE.to_bits() + 1), 1e-300, 5e-324];
        for x in edges {
            let (s, c) = sin_cos(x);
            let ([sl], [cl]) = sin_cos_lanes(&[x]);
            assert_eq!((s.to_bits(), c.to_bits()), (sl.to_bits(), cl.to_bits()), "sin_cos({x:e})");
        }
        for x in [708.0, -708.0, 709.78, -745.13, 710.0, -746.0, 1e300, -1e300, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(exp(x).to_bits(), exp_as_written(x).to_bits(), "exp({x:e})");
        }
        for a in [TANH_SMALL, TANH_SATURATED, 1.0, 19.0] {
            assert_eq!(tanh_large(a).to_bits(), (1.0 - 2.0 / (exp_as_written(2.0 * a) + 1.0)).to_bits());
        }
    }

    #[test]
    fn special_values() {
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(f64::INFINITY), f64::INFINITY);
        assert_eq!(exp(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp(710.0), f64::INFINITY);
        assert_eq!(exp(-746.0), 0.0);
        assert!(exp(f64::NAN).is_nan());
        assert_eq!(exp(-740.0), (-740.0f64).exp(), "subnormal result rounded once");
        assert_eq!(tanh(0.0).to_bits(), 0.0f64.to_bits());
        assert_eq!(tanh(-0.0).to_bits(), (-0.0f64).to_bits());
        assert_eq!(tanh(f64::INFINITY), 1.0);
        assert_eq!(tanh(f64::NEG_INFINITY), -1.0);
        assert_eq!(tanh(1e300), 1.0);
        assert!(tanh(f64::NAN).is_nan());
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        assert_eq!(sin_cos(-0.0).0.to_bits(), (-0.0f64).to_bits());
        let (s, c) = sin_cos(f64::INFINITY);
        assert!(s.is_nan() && c.is_nan());
        let (s, c) = sin_cos(f64::NAN);
        assert!(s.is_nan() && c.is_nan());
        // Beyond the reduction limit libm answers.
        assert_eq!(sin_cos(1e10), 1e10f64.sin_cos());
    }
}
