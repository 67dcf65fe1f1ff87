//! The per-step record of [`super::Stepper::step`], declared once: the `step_record!` list below
//! generates the struct, its flat numpy row ([`StepRecord::write_row`], columns
//! [`info_names`]) and the layout the Python binding builds its info dicts from
//! ([`RECORD_FIELDS`]). Adding an info key is one line of that list.

/// How a record field appears on the Python side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Show {
    /// Returned beside the info dict (Gymnasium's reward, terminated, truncated).
    Returned(Returned),
    /// `info[name]`, a float.
    Float,
    /// `info[name]`, an integer (a 0/1 flag).
    Int,
    /// `info[name]`, an array of two (joints 1 and 2); row columns `name_1`, `name_2`.
    Pair,
    /// A flag: `info[key]` is a dict of the following [`Show::Member`] fields on steps where it
    /// is 1; with `reason`, the dict ends with the episode's divergence reason.
    Group { key: &'static str, reason: bool },
    /// `info[group][key]` of the last [`Show::Group`].
    Member { key: &'static str, kind: MemberKind },
}

/// Which returned value a [`Show::Returned`] field is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Returned {
    Reward,
    Terminated,
    Truncated,
}

/// How a [`Show::Member`] value is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MemberKind {
    Float,
    Int,
    /// 0 or 1, shown as a bool.
    Flag,
    /// A funnel code (0 spec, 1 controller) shown as its name ([`funnel_name`]).
    Funnel,
}

/// The name of a funnel code of the record (`breach_funnel`).
pub fn funnel_name(code: f64) -> &'static str {
    if code < 0.5 { "spec" } else { "controller" }
}

/// One field of the record: its name, its width in the row (1, or 2 for a pair) and how it is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RecordField {
    pub name: &'static str,
    pub width: usize,
    pub show: Show,
}

/// A value the record can hold, and how it is written into the row.
pub trait Column {
    const WIDTH: usize;
    fn write(&self, out: &mut [f64]);
}

impl Column for f64 {
    const WIDTH: usize = 1;
    fn write(&self, out: &mut [f64]) {
        out[0] = *self;
    }
}

impl Column for [f64; 2] {
    const WIDTH: usize = 2;
    fn write(&self, out: &mut [f64]) {
        out[..2].copy_from_slice(self);
    }
}

impl Column for bool {
    const WIDTH: usize = 1;
    fn write(&self, out: &mut [f64]) {
        out[0] = f64::from(u8::from(*self));
    }
}

impl Column for usize {
    const WIDTH: usize = 1;
    fn write(&self, out: &mut [f64]) {
        out[0] = *self as f64;
    }
}

macro_rules! step_record {
    ($($(#[doc = $doc:literal])* $field:ident: $ty:ty => $show:expr,)*) => {
        /// What one agent step reports (see the list in `step/record.rs`); `Default` is the
        /// record of an env that did not step (all zeros).
        #[derive(Clone, Copy, Debug, Default, PartialEq)]
        pub struct StepRecord {
            $($(#[doc = $doc])* pub $field: $ty,)*
        }

        /// The fields of [`StepRecord`], in row order.
        pub const RECORD_FIELDS: &[RecordField] = &[
            $(RecordField { name: stringify!($field), width: <$ty as Column>::WIDTH, show: $show },)*
        ];

        impl StepRecord {
            /// Write the record as one row of [`INFO_DIM`] numbers (columns [`info_names`]).
            pub fn write_row(&self, row: &mut [f64]) {
                let mut k = 0;
                $(
                    self.$field.write(&mut row[k..k + <$ty as Column>::WIDTH]);
                    k += <$ty as Column>::WIDTH;
                )*
                debug_assert_eq!(k, INFO_DIM);
            }
        }
    };
}

step_record! {
    /// Total reward, ((track + torque) + rate) + breach.
    reward: f64 => Show::Returned(Returned::Reward),
    reward_track: f64 => Show::Float,
    reward_torque: f64 => Show::Float,
    reward_rate: f64 => Show::Float,
    reward_breach: f64 => Show::Float,
    /// 1 on a step outside the funnel or ending in a breach (safe-RL cost), else 0.
    cost: f64 => Show::Float,
    /// The same event as an integer flag.
    constraint_violation: bool => Show::Int,
    /// |e_i| / F_i − 1 per joint (≤ 0 inside the funnel).
    constraint_values: [f64; 2] => Show::Pair,
    /// Time at the end of the step (s).
    t: f64 => Show::Float,
    q: [f64; 2] => Show::Pair,
    dq: [f64; 2] => Show::Pair,
    e: [f64; 2] => Show::Pair,
    /// The active spec bound per joint (rad).
    bound: [f64; 2] => Show::Pair,
    /// The agent's added torque (N·m).
    agent_torque: [f64; 2] => Show::Pair,
    /// PCC gains in force during the step.
    gain_c: [f64; 2] => Show::Pair,
    gain_k: [f64; 2] => Show::Pair,
    /// RMS of the applied torque over the step (N·m).
    torque_rms: [f64; 2] => Show::Pair,
    terminated: bool => Show::Returned(Returned::Terminated),
    truncated: bool => Show::Returned(Returned::Truncated),
    /// The episode ended in a funnel breach.
    breach: bool => Show::Group { key: "breach", reason: false },
    breach_t: f64 => Show::Member { key: "t", kind: MemberKind::Float },
    breach_joint: usize => Show::Member { key: "joint", kind: MemberKind::Int },
    breach_error: f64 => Show::Member { key: "error", kind: MemberKind::Float },
    breach_bound: f64 => Show::Member { key: "bound", kind: MemberKind::Float },
    /// 0: the spec funnel, 1: the controller's own funnel.
    breach_funnel: f64 => Show::Member { key: "funnel", kind: MemberKind::Funnel },
    /// Found between two ticks by the dense-time margin (`Breach::between_samples`).
    breach_between_samples: bool => Show::Member { key: "between_samples", kind: MemberKind::Flag },
    /// The episode diverged.
    diverged: bool => Show::Group { key: "divergence", reason: true },
    divergence_t: f64 => Show::Member { key: "t", kind: MemberKind::Float },
    divergence_joint: usize => Show::Member { key: "joint", kind: MemberKind::Int },
}

/// Entries of a record row.
pub const INFO_DIM: usize = {
    let mut n = 0;
    let mut i = 0;
    while i < RECORD_FIELDS.len() {
        n += RECORD_FIELDS[i].width;
        i += 1;
    }
    n
};

/// The row column of a returned value; a build error if the record has none.
const fn returned_column(which: Returned) -> usize {
    let (mut i, mut col) = (0, 0);
    while i < RECORD_FIELDS.len() {
        if let Show::Returned(r) = RECORD_FIELDS[i].show
            && r as u8 == which as u8
        {
            return col;
        }
        col += RECORD_FIELDS[i].width;
        i += 1;
    }
    panic!("the step record has no field returned as this value")
}

/// Row columns of the values returned beside the info dict.
pub const REWARD_COLUMN: usize = returned_column(Returned::Reward);
pub const TERMINATED_COLUMN: usize = returned_column(Returned::Terminated);
pub const TRUNCATED_COLUMN: usize = returned_column(Returned::Truncated);

/// The column names of a record row, in order (a pair's columns are `name_1`, `name_2`).
pub fn info_names() -> Vec<String> {
    let mut out = Vec::with_capacity(INFO_DIM);
    for f in RECORD_FIELDS {
        if f.width == 2 {
            out.extend([format!("{}_1", f.name), format!("{}_2", f.name)]);
        } else {
            out.push(f.name.to_string());
        }
    }
    out
}

/// The first column of every field, in [`RECORD_FIELDS`] order.
pub fn columns() -> Vec<usize> {
    RECORD_FIELDS
        .iter()
        .scan(0, |k, f| {
            let c = *k;
            *k += f.width;
            Some(c)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    // The row holds the values written, bit for bit.
    #![allow(clippy::float_cmp)]
    use super::*;

    #[test]
    fn the_row_follows_the_declaration() {
        let rec = StepRecord {
            reward: 1.5,
            gain_c: [2.0, 3.0],
            diverged: true,
            divergence_joint: 2,
            ..StepRecord::default()
        };
        let mut row = [f64::NAN; INFO_DIM];
        rec.write_row(&mut row);
        let names = info_names();
        let at = |n: &str| row[names.iter().position(|x| x == n).unwrap()];
        assert_eq!(names.len(), INFO_DIM);
        assert_eq!((at("reward"), at("gain_c_1"), at("gain_c_2")), (1.5, 2.0, 3.0));
        assert_eq!((at("diverged"), at("divergence_joint"), at("breach")), (1.0, 2.0, 0.0));
        assert!(row.iter().all(|x| x.is_finite()), "every column written");
    }

    #[test]
    fn members_follow_a_group() {
        let mut in_group = false;
        for f in RECORD_FIELDS {
            match f.show {
                Show::Group { .. } => in_group = true,
                Show::Member { .. } => assert!(in_group, "{} has no group before it", f.name),
                _ => assert!(!in_group, "{} after a group must be a member", f.name),
            }
        }
    }
}
