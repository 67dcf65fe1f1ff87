//! [`Batched`]: an argmin problem whose generation is one call of a batch function, for the
//! tuner and the falsifier, whose rollouts go to an evaluator a batch at a time.

use std::sync::Mutex;

use argmin::core::{CostFunction, Error as ArgminError};

use super::Fitness;
use crate::error::TunerError;

/// The fitness of a batch of points, or the error that stops the run.
pub type BatchFn<'a> = dyn Fn(&[&[f64]]) -> Result<Vec<Fitness>, TunerError> + Sync + 'a;

/// An argmin problem evaluating a whole generation with one call of `batch`. Its error is kept
/// in `error` for the caller ([`Batched::error_of`]): argmin's error type would lose the
/// [`TunerError`] and with it the exit code.
#[derive(Clone, Copy)]
pub struct Batched<'a> {
    batch: &'a BatchFn<'a>,
    error: &'a Mutex<Option<TunerError>>,
}

impl<'a> Batched<'a> {
    pub fn new(batch: &'a BatchFn<'a>, error: &'a Mutex<Option<TunerError>>) -> Self {
        Self { batch, error }
    }

    /// The error that ended a run of this problem: the batch's own, or argmin's as an optimiser
    /// failure.
    pub fn error_of(&self, e: ArgminError) -> TunerError {
        self.error.lock().unwrap_or_else(|p| p.into_inner()).take().unwrap_or(TunerError::Optimiser(e.to_string()))
    }
}

impl CostFunction for Batched<'_> {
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
