//! The lane vocabulary of the batched engine: [`LANES`] rollouts side by side, one `f64` of
//! each per [`Lanes`], the `soa!` struct-of-arrays mirror of a scalar type, and `Vectors`,
//! whole-lane arithmetic on the CPU's vectors. A leaf: the physics modules build their `*Lanes`
//! mirrors from it, and the engine in [`crate::batch`] runs them.

use pulp::Simd;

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
