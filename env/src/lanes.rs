//! The lane vocabulary of the batched engine: [`LANES`] rollouts side by side, one `f64` of
//! each per [`Lanes`], the `soa!` struct-of-arrays mirror of a scalar type, and `Vectors`,
//! whole-lane arithmetic on the CPU's vectors. A leaf: the physics modules build their `*Lanes`
//! mirrors from it, and the engine in [`crate::batch`] runs them. [`Real`] and [`Packed`] let a
//! routine be written once for one rollout (`f64`) and for [`LANES`] of them (the serial chain's
//! dynamics).

use pulp::Simd;
pub use simba::simd::SimdValue;
use simba::simd::{AutoSimd, SimdRealField};

use crate::math;

/// Rollouts per lockstep batch: one AVX-512 register of `f64`, two AVX2 registers.
pub const LANES: usize = 8;

/// One `f64` per lane.
pub type Lanes = [f64; LANES];

/// A struct-of-arrays mirror of a `Copy` struct: one `[f64; LANES]` per `f64` field and two
/// per `[f64; 2]` field (`pairs`), so that a loop over lanes loads each field contiguously;
/// `get(l)` rebuilds lane `l`'s value and `set(l, v)` stores one. The struct literal in `get`
/// names every field, so a field added to the original and not here is a compile error.
macro_rules! soa {
    ($(#[$m:meta])* $vis:vis struct $name:ident of $src:ident { $($f:ident),* $(,)? ; pairs: $($p:ident),* $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Debug, Default)]
        $vis struct $name {
            $(pub(crate) $f: $crate::lanes::Lanes,)*
            $(pub(crate) $p: [$crate::lanes::Lanes; 2],)*
        }

        impl $name {
            #[inline(always)]
            pub(crate) fn get(&self, l: usize) -> $src {
                $src { $($f: self.$f[l],)* $($p: [self.$p[0][l], self.$p[1][l]],)* }
            }

            pub(crate) fn set(&mut self, l: usize, v: &$src) {
                $(self.$f[l] = v.$f;)*
                $((self.$p[0][l], self.$p[1][l]) = (v.$p[0], v.$p[1]);)*
            }
        }
    };
}
pub(crate) use soa;

/// Whole-[`Lanes`] arithmetic on the CPU's vectors (`S` is what `pulp` detected: one AVX-512
/// register holds the 8 lanes, AVX2 two, the fallback 8 scalars), IEEE operations one by one
/// (no fused multiply-add). For the loops over RBF units and RK4 stages: a plain loop over
/// lanes nested in those would be vectorised along the units, with gathers.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Vectors<S>(pub S);

impl<S: Simd> Vectors<S> {
    #[inline(always)]
    fn zip(self, a: &Lanes, b: &Lanes, op: impl Fn(S, S::f64s, S::f64s) -> S::f64s) -> Lanes {
        let mut out = [0.0; LANES];
        let (o, rest) = S::as_mut_simd_f64s(&mut out);
        debug_assert!(rest.is_empty(), "LANES is a multiple of every vector width");
        let (a, _) = S::as_simd_f64s(a);
        let (b, _) = S::as_simd_f64s(b);
        for ((o, a), b) in o.iter_mut().zip(a).zip(b) {
            *o = op(self.0, *a, *b);
        }
        out
    }

    #[inline(always)]
    pub(crate) fn add(self, a: &Lanes, b: &Lanes) -> Lanes {
        self.zip(a, b, |s, a, b| s.add_f64s(a, b))
    }

    #[inline(always)]
    pub(crate) fn sub(self, a: &Lanes, b: &Lanes) -> Lanes {
        self.zip(a, b, |s, a, b| s.sub_f64s(a, b))
    }

    #[inline(always)]
    pub(crate) fn mul(self, a: &Lanes, b: &Lanes) -> Lanes {
        self.zip(a, b, |s, a, b| s.mul_f64s(a, b))
    }
}

/// [`LANES`] rollouts' values of one quantity with whole-lane arithmetic: nalgebra's own SIMD
/// scalar (simba's `AutoSimd`), every operation one IEEE operation per lane, so that a
/// nalgebra routine generic over [`Real`] gives each lane the bits it gives one `f64`.
pub type Packed = AutoSimd<Lanes>;

/// A number the serial chain's dynamics compute with: `f64` for one rollout, [`Packed`] for
/// [`LANES`] of them. Arithmetic comes from nalgebra's `SimdRealField` (the same operations in
/// the same order for both: nalgebra's fixed-size routines are generic, with no special path for
/// `f64`); the elementary functions are [`crate::math`]'s, whose lane versions give every lane
/// the scalar call's bits. `T::splat(x)` (simba's [`SimdValue`]) is x in every lane.
pub trait Real: SimdRealField<Element = f64> + Copy {
    /// (sin x, cos x): [`math::sin_cos`] per lane.
    fn sin_cos(self) -> (Self, Self);
    /// [`math::tanh`] per lane.
    fn tanh(self) -> Self;
    /// The value where it is > 0 and finite, NaN elsewhere (a Cholesky pivot: NaN then spreads
    /// to the whole solution of that lane).
    fn positive_or_nan(self) -> Self;
    /// The correctly rounded square root (IEEE), per lane.
    fn sqrt(self) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        math::sin_cos(self)
    }

    #[inline(always)]
    fn tanh(self) -> Self {
        math::tanh(self)
    }

    #[inline(always)]
    fn positive_or_nan(self) -> Self {
        if self > 0.0 && self.is_finite() { self } else { f64::NAN }
    }

    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

impl Real for Packed {
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        let (s, c) = math::sin_cos_lanes(&self.0);
        (AutoSimd(s), AutoSimd(c))
    }

    #[inline(always)]
    fn tanh(self) -> Self {
        AutoSimd(math::tanh_lanes(&self.0))
    }

    #[inline(always)]
    fn positive_or_nan(self) -> Self {
        AutoSimd(self.0.map(f64::positive_or_nan))
    }

    #[inline(always)]
    fn sqrt(self) -> Self {
        AutoSimd(self.0.map(f64::sqrt))
    }
}
