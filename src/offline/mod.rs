//! The laptop's engineering room: gain synthesis (Theorem 1, LMI (14)),
//! damper identification, the paper's reproduction tables, the full-car
//! scorecard, plots and candump decoding. Never linked into the daemon.

pub mod authenticity;
#[cfg(feature = "synth")]
pub mod axles;
#[cfg(feature = "synth")]
pub mod budget;
pub mod candump;
pub mod decoded;
pub mod evaluate;
pub mod fit;
#[cfg(feature = "synth")]
pub mod full_car_linear;
pub mod lab;
pub mod lmi;
#[cfg(feature = "plot")]
pub mod plot;
pub mod replay;
pub mod ride;
pub mod rig;
#[cfg(feature = "synth")]
pub mod synth;
pub mod weighting;
