//! [`Batched`]: an argmin problem whose generation is one call of a batch function, for the
//! tuner and the falsifier, whose rollouts go to an evaluator a batch at a time.

use std::sync::Mutex;

use argmin::core::{CostFunction, Error as ArgminError};

use super::Fitness;

/// The fitness of a batch of points, or the caller's error `E` that stops the run.
pub type BatchFn<'a, E> = dyn Fn(&[&[f64]]) -> Result<Vec<Fitness>, E> + Sync + 'a;

/// An argmin problem evaluating a whole generation with one call of `batch`. Its error is kept
/// in `error` for the caller ([`Batched::error_of`]): argmin's error type would lose the
/// caller's error (and with it, say, an exit code).
pub struct Batched<'a, E> {
    batch: &'a BatchFn<'a, E>,
    error: &'a Mutex<Option<E>>,
}

impl<E> Clone for Batched<'_, E> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<E> Copy for Batched<'_, E> {}

impl<'a, E> Batched<'a, E> {
    pub fn new(batch: &'a BatchFn<'a, E>, error: &'a Mutex<Option<E>>) -> Self {
        Self { batch, error }
    }

    /// The error that ended a run of this problem: the batch's own, or argmin's own failure
    /// (`E::from` it).
    pub fn error_of(&self, e: ArgminError) -> E
    where
        E: From<ArgminError>,
    {
        self.error.lock().unwrap_or_else(|p| p.into_inner()).take().unwrap_or_else(|| E::from(e))
    }
}

impl<E: std::fmt::Display + Send> CostFunction for Batched<'_, E> {
    type Param = Vec<f64>;
    type Output = Fitness;

    fn cost(&self, x: &Vec<f64>) -> Result<Fitness, ArgminError> {
        self.bulk_cost(std::slice::from_ref(x)).map(|mut v| v.remove(0))
    }

    fn bulk_cost<P>(&self, xs: &[P]) -> Result<Vec<Fitness>, ArgminError>
    where
        P: std::borrow::Borrow<Vec<f64>> + argmin::core::SyncAlias,
        Self::Output: argmin::core::SendAlias,
        Self: argmin::core::SyncAlias,
    {
        let xs: Vec<&[f64]> = xs.iter().map(|x| x.borrow().as_slice()).collect();
        (self.batch)(&xs).map_err(|e| {
            let message = e.to_string();
            *self.error.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
            ArgminError::msg(message)
        })
    }
}
